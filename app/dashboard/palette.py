"""Colours, dashes and markers of the dashboard: the Okabe-Ito colour-blind-safe palette.

Every method keeps one colour, one line dash and one marker symbol on every figure,
so a reader who cannot tell two colours apart still tells the methods apart.

References
----------
Okabe M., Ito K. (2008) "Color Universal Design (CUD): how to make figures and
presentations that are friendly to colorblind people", https://jfly.uni-koeln.de/color/
"""
from __future__ import annotations

from typing import Final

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

#: Methods in drawing order.
METHOD_LABELS: Final[dict[str, str]] = {
    "poff": "POFF (video + pose)",
    "kinect": "Kinect skeleton (baseline)",
    "accelerometer": "Accelerometer (ground truth)",
    "marker": "Green marker (baseline)",
    "fusion": "Camera + IMU fusion (research)",
}
#: Short names for legends (the plots are narrow).
METHOD_LEGEND: Final[dict[str, str]] = {
    "poff": "POFF", "kinect": "Kinect skeleton (baseline)",
    "accelerometer": "Accelerometer (truth)", "marker": "Marker", "fusion": "Fusion",
}
METHOD_SHORT: Final[dict[str, str]] = {
    "poff": "POFF", "kinect": "Kinect", "accelerometer": "Accelerometer",
    "marker": "Marker", "fusion": "Fusion",
}
METHOD_COLOURS: Final[dict[str, str]] = {
    "poff": OKABE_ITO["blue"],
    "kinect": OKABE_ITO["orange"],
    "accelerometer": OKABE_ITO["bluish_green"],
    "marker": OKABE_ITO["reddish_purple"],
    "fusion": OKABE_ITO["sky_blue"],
}
METHOD_DASHES: Final[dict[str, str]] = {
    "poff": "solid", "kinect": "dash", "accelerometer": "dot",
    "marker": "dashdot", "fusion": "longdash",
}
METHOD_SYMBOLS: Final[dict[str, str]] = {
    "poff": "circle", "kinect": "square", "accelerometer": "diamond",
    "marker": "cross", "fusion": "x",
}

#: Shades behind the clinical amplitude bands (light greys: they must not compete with data).
BAND_FILLS: Final[tuple[str, ...]] = ("#F7F7F7", "#EBEBEB", "#DCDCDC", "#CCCCCC")

#: Colour used for annotations and the alignment curve.
INK: Final[str] = OKABE_ITO["black"]
ACCENT: Final[str] = OKABE_ITO["vermillion"]
