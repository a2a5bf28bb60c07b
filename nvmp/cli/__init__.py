"""The command line: `nvmp platform | ik | fk | serve | meshes | convert | analyze` (the console
script is nvmp.cli.cli:main). The top layer: it may import every other layer; nothing imports it.
"""
