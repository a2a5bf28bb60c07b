"""The command line: `nvmp platform | ik | fk | serve | core | web | meshes | convert | analyze`
(the console script is nvmp.cli.cli:main; `supervisor` runs `serve --workers N`). The top layer:
it may import every other layer; nothing imports it.
"""
