#!/usr/bin/env python3
"""Figures of rectangles of a PNG screenshot, for test_report_browser (standard library only).

Usage: png_regions.py SHOT.png NAME:X,Y,W,H[;NAME:X,Y,W,H...]
Prints one line per rectangle: NAME DISTINCT_COLOURS INK CHROMATIC PIXELS, where INK counts
pixels that are not the page's white and CHROMATIC those of a clear colour (not grey: the
largest and smallest channel differ by more than 40), i.e. data drawn rather than text or frames.
Exits 1 on a PNG it cannot read.
"""
import struct
import sys
import zlib


def decode(path):
    """(width, height, channels, rows): rows are bytes of 8-bit RGB or RGBA pixels."""
    with open(path, "rb") as f:
        blob = f.read()
    if blob[:8] != b"\x89PNG\r\n\x1a\n":
        raise ValueError("not a PNG")
    pos, idat, width = 8, [], None
    while pos < len(blob):
        (length,) = struct.unpack(">I", blob[pos:pos + 4])
        kind, body = blob[pos + 4:pos + 8], blob[pos + 8:pos + 8 + length]
        pos += 12 + length
        if kind == b"IHDR":
            width, height, depth, colour, _, _, interlace = struct.unpack(">IIBBBBB", body)
            if depth != 8 or colour not in (2, 6) or interlace != 0:
                raise ValueError("only 8-bit RGB/RGBA, not interlaced")
            channels = 3 if colour == 2 else 4
        elif kind == b"IDAT":
            idat.append(body)
        elif kind == b"IEND":
            break
    if width is None:
        raise ValueError("no IHDR")
    raw = zlib.decompress(b"".join(idat))
    stride = width * channels
    rows, prev = [], bytearray(stride)
    for y in range(height):
        start = y * (stride + 1)
        kind, line = raw[start], bytearray(raw[start + 1:start + 1 + stride])
        if kind == 1:  # Sub
            for i in range(channels, stride):
                line[i] = (line[i] + line[i - channels]) & 255
        elif kind == 2:  # Up
            line = bytearray((a + b) & 255 for a, b in zip(line, prev))
        elif kind == 3:  # Average
            for i in range(channels):
                line[i] = (line[i] + (prev[i] >> 1)) & 255
            for i in range(channels, stride):
                line[i] = (line[i] + ((line[i - channels] + prev[i]) >> 1)) & 255
        elif kind == 4:  # Paeth
            for i in range(channels):
                line[i] = (line[i] + prev[i]) & 255
            for i in range(channels, stride):
                a, b, c = line[i - channels], prev[i], prev[i - channels]
                if a == b == c:  # a flat area: every predictor is the same
                    line[i] = (line[i] + a) & 255
                    continue
                p = a + b - c
                pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
                line[i] = (line[i] + (a if pa <= pb and pa <= pc else b if pb <= pc else c)) & 255
        elif kind != 0:
            raise ValueError("bad filter type %d" % kind)
        rows.append(bytes(line))
        prev = line
    return width, height, channels, rows


def main():
    width, height, channels, rows = decode(sys.argv[1])
    for spec in sys.argv[2].split(";"):
        name, box = spec.split(":")
        x, y, w, h = (int(v) for v in box.split(","))
        x0, y0 = max(0, x), max(0, y)
        x1, y1 = min(width, x + w), min(height, y + h)
        colours, ink, chromatic = set(), 0, 0
        for r in range(y0, y1):
            seg = rows[r][x0 * channels:x1 * channels]
            for px in zip(seg[0::channels], seg[1::channels], seg[2::channels]):
                colours.add(px)
                if px != (255, 255, 255):
                    ink += 1
                    if max(px) - min(px) > 40:
                        chromatic += 1
        print(name, len(colours), ink, chromatic, max(0, x1 - x0) * max(0, y1 - y0))


if __name__ == "__main__":
    try:
        main()
    except (OSError, ValueError, zlib.error) as e:
        print("png_regions.py: %s" % e, file=sys.stderr)
        sys.exit(1)
