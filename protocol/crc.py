"""Frame check sequence of the serial framing.

CRC-16/IBM-3740 in the reveng catalogue, better known as CRC-16/CCITT-FALSE: width 16,
poly 0x1021, init 0xFFFF, refin false, refout false, xorout 0x0000, check("123456789") = 0x29B1.
Not CRC-16/XMODEM (init 0x0000, check 0x31C3) nor CRC-16/KERMIT (reflected, check 0x2189), which
are also sold as "CRC-16-CCITT".

Why not CRC-32/MPEG-2, which the STM32F4 CRC unit computes: the unit takes 32-bit words only, so
byte-length frames need padding rules, and at 2-3 frames per 10 ms a 512-byte table CRC costs the
board microseconds. Two bytes less per frame matter more on a 115200-baud link. Polynomial 0x1021
has Hamming distance 4 up to 32751 data bits, so every 1-, 2- and 3-bit error in our frames
(at most 39 bytes) is detected, and (x + 1) divides it, so every odd number of flipped bits is too.
"""

from __future__ import annotations

import binascii

CRC_NAME = "CRC-16/IBM-3740 (CRC-16/CCITT-FALSE)"
CRC_CHECK = (b"123456789", 0x29B1)


def crc16(data: bytes | bytearray | memoryview) -> int:
    # binascii.crc_hqx is the non-reflected 0x1021 CRC with the initial value passed in.
    return binascii.crc_hqx(data, 0xFFFF)
