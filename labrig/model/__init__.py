"""The assumed-modes model of the slewing rig (Eqs. 1–26): beam modes, motor, plant,
measurements."""

from labrig.model.beam import CantileverModes, cantilever_roots
from labrig.model.plant import Plant, build_plant

__all__ = ["CantileverModes", "cantilever_roots", "Plant", "build_plant"]
