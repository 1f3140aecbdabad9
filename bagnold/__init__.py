"""bagnold: verification and analysis of dense granular chute flows across DEM engines.

Built on Ertas, Grest, Halsey, Levine & Silbert, "Gravity-driven dense granular flows"
(2000). Reduced units throughout: lengths in particle diameters d, masses in particle masses
m, accelerations in g; times in sqrt(d/g), stresses in mg/d^2 (3D) or mg/d (2D).

Data flows one way: Scene -> engine (reference engine or adapter) -> run directory ->
analysis -> studies -> report.
"""

__version__ = "0.1.0"
