"""Colours, dashes and markers of the dashboard: the Okabe-Ito colour-blind-safe palette.

Every method keeps one colour, one line dash and one marker symbol on every figure,
so a reader who cannot tell two colours apart still tells the methods apart.

References
----------
Okabe M., Ito K. (2008) "Color Universal Design (CUD): how to make figures and
presentations that are friendly to colorblind people", https://jfly.uni-koeln.de/color/
"""
from __future__ import annotations

from collections.abc import Mapping
from typing import Final

from app.analysis.methods import ByMethod

#: The eight Okabe-Ito colours.
OKABE_ITO: Final[dict[str, str]] = {
    "black": "#000000",
    "orange": "#E69F00",
    "sky_blue": "#56B4E9",
    "bluish_green": "#009E73",
    "yellow": "#F0E442",
    "blue": "#0072B2",
    "vermillion": "#D55E00",
    "reddish_purple": "#CC79A7",
}

#: Each method's words, colour, dash and marker, in drawing order, as the method declares
#: them (:mod:`app.analysis.methods`): long labels, the legends' names (the plots are
#: narrow) and short names.
METHOD_LABELS: Final[Mapping[str, str]] = ByMethod(lambda m: m.label)
METHOD_LEGEND: Final[Mapping[str, str]] = ByMethod(lambda m: m.legend_label)
METHOD_SHORT: Final[Mapping[str, str]] = ByMethod(lambda m: m.short)
METHOD_COLOURS: Final[Mapping[str, str]] = ByMethod(lambda m: OKABE_ITO[m.colour])
METHOD_DASHES: Final[Mapping[str, str]] = ByMethod(lambda m: m.dash)
METHOD_SYMBOLS: Final[Mapping[str, str]] = ByMethod(lambda m: m.symbol)

#: Shades behind the clinical amplitude bands (light greys: they must not compete with data).
BAND_FILLS: Final[tuple[str, ...]] = ("#F7F7F7", "#EBEBEB", "#DCDCDC", "#CCCCCC")

#: Colour of annotations, the alignment curve and its chosen offset (told apart by
#: marker and dash): no method's colour, so no mark reads as a method.
INK: Final[str] = OKABE_ITO["black"]
