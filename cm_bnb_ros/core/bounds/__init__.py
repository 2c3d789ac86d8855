"""Upper bounds of the contrast over a box of angular velocities.

One module per bound family, each with its proof; the disc geometry they share; the
device twin of the continuous bound.
"""
