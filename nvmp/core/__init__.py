"""The numerical core: DOFs, the platform model, rotations, kinematics, limits, DOF scaling,
velocity/acceleration-limited motion, rigid-body dynamics, scene transforms and the demo motion.
Arrays in, arrays out: plain functions over numpy arrays (and the immutable `Platform`), no files,
sockets, threads or GUI. It may import numpy, numba for compiled kernels (`ik_kernel`, cached
machine code, with a numpy fallback), the standard library's pure parts, and nothing else of
NVMP; in particular no matplotlib, trimesh, viser, pygame or socket (import-linter checks).
"""
