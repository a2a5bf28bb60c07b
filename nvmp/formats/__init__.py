"""Bytes and text <-> arrays and objects: platform TOML files (and the default platform's data),
ride files (16-bit binary, CSV), CSV rows, the Moog 6DOF2000E packet layouts, NVMP's own network
frames, joystick mapping TOML and the plain joystick device data types. No sockets, no threads;
a file is opened only at a path the caller gives. It may import nvmp.core, numpy and the standard
library, never the layers above it.
"""
