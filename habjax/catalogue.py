"""The named choices of habjax's inputs, as plain data (no jax, no NumPy).

The balloon catalogue, the lifting gases, the parachute table, the balloon drag laws and
the output formats are what a ``--help`` lists and a flag is checked against, so they
live here, where the command line reads them without importing the engine;
:mod:`habjax.balloon`, :mod:`habjax.parachute`, :mod:`habjax.drag` and
:mod:`habjax.io.formats` build on them and export the same names.
"""

from __future__ import annotations

from typing import NamedTuple

__all__ = [
    "BALLOON_CATALOGUE",
    "BALLOON_MODELS",
    "CDA_MODELS",
    "CD_MODELS",
    "FORMATS",
    "GASES",
    "PARACHUTE_TYPES",
    "TERRAIN_RADIUS_KM",
    "ParachuteType",
]

GASES = {"helium": 4.002602e-3, "hydrogen": 2.01588e-3}  # molar mass [kg/mol]

# key: (manufacturer, mass g, burst diameter m or None, Cd) -- CUSF burst calculator.
BALLOON_CATALOGUE: dict[str, tuple[str, float, float | None, float]] = {
    "h100": ("Hwoyee", 100, 2.00, 0.25),
    "h200": ("Hwoyee", 200, 2.97, 0.25),
    "h300": ("Hwoyee", 300, 4.30, 0.25),
    "h350": ("Hwoyee", 350, 4.80, 0.25),
    "h400": ("Hwoyee", 400, None, 0.25),
    "h500": ("Hwoyee", 500, 5.80, 0.25),
    "h600": ("Hwoyee", 600, 6.50, 0.30),
    "h750": ("Hwoyee", 750, 6.90, 0.30),
    "h800": ("Hwoyee", 800, 7.00, 0.30),
    "h950": ("Hwoyee", 950, None, 0.30),
    "h1000": ("Hwoyee", 1000, 8.00, 0.30),
    "h1200": ("Hwoyee", 1200, 9.10, 0.25),
    "h1500": ("Hwoyee", 1500, None, 0.25),
    "h1600": ("Hwoyee", 1600, 10.00, 0.25),
    "h2000": ("Hwoyee", 2000, 11.00, 0.25),
    "h3000": ("Hwoyee", 3000, 12.00, 0.25),
    "k50": ("Kaymont Totex", 50, 0.88, 0.25),
    "k100": ("Kaymont Totex", 100, 1.96, 0.25),
    "k150": ("Kaymont Totex", 150, 2.52, 0.25),
    "k200": ("Kaymont Totex", 200, 3.00, 0.25),
    "k300": ("Kaymont Totex", 300, 3.78, 0.25),
    "k350": ("Kaymont Totex", 350, 4.12, 0.25),
    "k450": ("Kaymont Totex", 450, None, 0.25),
    "k500": ("Kaymont Totex", 500, None, 0.25),
    "k600": ("Kaymont Totex", 600, 6.02, 0.30),
    "k700": ("Kaymont Totex", 700, None, 0.30),
    "k800": ("Kaymont Totex", 800, 7.00, 0.30),
    "k1000": ("Kaymont Totex", 1000, 7.86, 0.30),
    "k1200": ("Kaymont Totex", 1200, 8.63, 0.25),
    "k1500": ("Kaymont Totex", 1500, 9.44, 0.25),
    "k1600": ("Kaymont Totex", 1600, 9.71, 0.25),
    "k1800": ("Kaymont Totex", 1800, 9.98, 0.25),
    "k2000": ("Kaymont Totex", 2000, 10.54, 0.25),
    "k3000": ("Kaymont Totex", 3000, 13.00, 0.25),
    "k4000": ("Kaymont Totex", 4000, 15.06, 0.25),
    "p100": ("Pawan", 100, 1.6, 0.25),
    "p350": ("Pawan", 350, 4.0, 0.25),
    "p600": ("Pawan", 600, 5.8, 0.3),
    "p800": ("Pawan", 800, 6.6, 0.3),
    "p900": ("Pawan", 900, 7.0, 0.3),
    "p1200": ("Pawan", 1200, 8.0, 0.25),
    "p1600": ("Pawan", 1600, 9.5, 0.25),
    "p2000": ("Pawan", 2000, 10.2, 0.25),
}


class ParachuteType(NamedTuple):
    """One row of the seed's parachute table."""

    cd: float  # drag coefficient on the nominal (flat) canopy area [-]
    stability: float  # seed's stability score, 0 (poor) to 1 (excellent) [-]


PARACHUTE_TYPES: dict[str, ParachuteType] = {
    "flat": ParachuteType(cd=0.75, stability=0.3),
    "conical": ParachuteType(cd=0.72, stability=0.5),
    "hemispherical": ParachuteType(cd=0.90, stability=0.7),
    "cross": ParachuteType(cd=0.82, stability=0.9),
    "ringsail": ParachuteType(cd=0.73, stability=0.8),
}


#: Balloon drag laws of ``--balloon-cd-model`` (:mod:`habjax.drag`).
BALLOON_MODELS = ("constant", "fitted", "ultra-low", "astra", "sphere")

#: Output formats of ``--format`` (:mod:`habjax.io.formats`).
FORMATS = ("json", "tawhiri-json", "geojson", "kml", "csv", "png")

#: The fit's ascent Cd laws and parachute CdA laws (:mod:`habjax.fit.segments`).
CD_MODELS = ("constant", "crisis")
CDA_MODELS = ("constant", "altitude")

#: Terrain box half-width around a launch [km]: covers most flights' drift
#: (:data:`habjax.terrain.load.DEFAULT_RADIUS_KM`, ``habjax terrain fetch --radius-km``).
TERRAIN_RADIUS_KM = 300.0
