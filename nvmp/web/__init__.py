"""The browser simulator: the viser server and its 60 Hz loop, one tab's 3D scene and panels
(trainee, charts, joystick, network), chart specs and exports, GUI event guards, a web worker
of the multi-process server (`worker`, with `remote`, its stand-ins for the core's session and
services), and viser_adapter, the one module that touches viser's private names. The only layer
that imports viser. It may import every layer below it (io, sim, analysis, formats, core), never
nvmp.cli.
"""
