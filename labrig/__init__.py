"""labrig: control and data acquisition for a flexible-structure slewing rig.

The paper this implements: J.-N. Juang, L. G. Horta, H. H. Robertshaw,
"A Slewing Control Experiment for Flexible Structures", JGCD 9(5), 1986.
"""

__version__ = "0.1.0"
