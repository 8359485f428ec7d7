#!/usr/bin/env python3
"""Builds assets/fonts/DejaVuSans-plot.ttf, the font embedded for plot text (src/plot.rs).

plotters 0.3.7's ab_glyph text drawing places each glyph's ink at the pen position, ignoring
the glyph's left side bearing, so a '.' is drawn flush against the digit before it and reads
as a gap ("0 9" for 0.9). This gives every glyph a zero-length contour at x = 0, so the ink's
bounding box starts at the pen and the ink lands where the font puts it. The contour has no
area: nothing else about the glyphs changes. The font is also cut to the characters plots use.

Input: DejaVu Sans 2.37 (Debian `fonts-dejavu-core`); needs `pip install fonttools`.
    python3 scripts/make-plot-font.py [/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf]
"""
import array
import sys

from fontTools import subset
from fontTools.ttLib import TTFont
from fontTools.ttLib.tables._g_l_y_f import GlyphCoordinates

SOURCE = sys.argv[1] if len(sys.argv) > 1 else "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf"
OUT = "assets/fonts/DejaVuSans-plot.ttf"
# Printable ASCII, Latin-1, dashes, minus, ellipsis, multiplication sign, degree, micro.
UNICODES = list(range(0x20, 0x7F)) + list(range(0xA0, 0x100)) + [0x2013, 0x2014, 0x2212, 0x2026]

font = TTFont(SOURCE)
options = subset.Options()
options.layout_features = ["kern"]
options.name_IDs = ["*"]
options.notdef_outline = True
sub = subset.Subsetter(options)
sub.populate(unicodes=UNICODES)
sub.subset(font)

glyf = font["glyf"]
changed = 0
for name in font.getGlyphOrder():
    g = glyf[name]
    if g.numberOfContours <= 0 or g.xMin <= 0:
        continue  # composite, empty, or already starting at (or left of) the pen
    coords = list(g.coordinates) + [(0, g.yMin), (0, g.yMin)]
    g.coordinates = GlyphCoordinates(coords)
    g.endPtsOfContours = list(g.endPtsOfContours) + [len(coords) - 1]
    g.flags = array.array("B", list(g.flags) + [1, 1])
    g.numberOfContours += 1
    changed += 1
font.save(OUT)
print(f"{OUT}: {len(font.getGlyphOrder())} glyphs, {changed} given a pen-origin contour")
