"""Physics and algorithms of the exoskeleton test stand, free of any FMI code.

Conventions (the single source of truth is docs/interfaces.md): the arm moves
in the x-z plane, x forward, z up, origin on the shoulder axis; segment angles
phi1, phi2 are absolute, measured from the downward vertical, positive towards
+x; torques are positive in the sense of positive angles; SI units throughout.
"""
