"""drake_prioctl: prioritized, observer-compensated, null-space-compliant control on Drake.

The reference implementation of Karami, Sadeghian, Keshmiri and Oriolo, "Force, orientation and
position control in redundant manipulators in prioritized scheme with null space compliance",
Control Engineering Practice 2019. Equation numbers in docstrings refer to that paper.
"""

__version__ = "0.1.0"
