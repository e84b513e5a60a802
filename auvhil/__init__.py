"""auvhil: the command-line front end that wires host, emulator and protocol together."""
