"""The command line as a user meets it: every subcommand answers --help; bad input exits 2."""

import subprocess
import sys

import pytest

from auvhil.cli import SUBCOMMANDS, main
from vehicle.scenario import SCENARIO_DIR


def auvhil(*args):
    return subprocess.run([sys.executable, "-m", "auvhil.cli", *args], capture_output=True, text=True, timeout=120)


def test_help_lists_every_subcommand():
    out = auvhil("--help")
    assert out.returncode == 0
    for name in SUBCOMMANDS:
        assert name in out.stdout


@pytest.mark.parametrize("name", sorted(SUBCOMMANDS))
def test_each_subcommand_has_help(name, capsys):
    with pytest.raises(SystemExit) as info:
        main([name, "--help"])
    assert info.value.code == 0
    assert "usage: auvhil " + name in capsys.readouterr().out


def test_scenario_check_accepts_the_shipped_scenarios(capsys):
    for name in ("pool", "paper-static", "paper-dynamic"):
        assert main(["scenario", "check", name]) == 0
    assert "pool.toml: ok" in capsys.readouterr().out


def test_scenario_check_rejects_nonsense_with_the_key(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    vehicle = SCENARIO_DIR / "vehicles" / "bluerov2_heavy.toml"
    bad.write_text(f'[vehicle]\nplant = "{vehicle}"\n[mission]\ngoal_m = [1, 2, 3]\n[controller]\nhorizon = -3\n')
    assert main(["scenario", "check", str(bad)]) == 2
    out = capsys.readouterr().out
    assert "horizon = -3" in out and str(bad) in out


def test_sim_rejects_a_missing_scenario(capsys):
    assert main(["sim", "--scenario", "no-such-scenario"]) == 2
    assert "not found" in capsys.readouterr().out
