"""handcli: hand-object configuration estimation for underactuated tendon-driven hands.

Implements Hang, Bircher, Morgan, Dollar, "Hand-object configuration estimation
using particle filters for dexterous in-hand manipulation" (IJRR). Equation and
algorithm numbers in docstrings refer to that paper.
"""

__version__ = "0.1.0"
