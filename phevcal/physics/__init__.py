"""Physical components of the PHEV: pure functions and small map classes, numpy-vectorised.

road_load (wheel demand), engine_map (quasi-static fuel, OOL), engine_mvm (Eq. 2-9), thermal
(Eq. 10 + oil), machines (MG1/MG2 maps), battery (equivalent circuit, Eq. 21), powertrain (Eq. 1
modes), fuel (Eq. 11), quasi_static (the ECMS/DP kernel), plant (PhysicsPlant), effects.
"""
