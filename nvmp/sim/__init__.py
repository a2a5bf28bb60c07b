"""The simulation: per-tab sessions (`session`: its input source from `sources`, its park phase
from `park`, its settings), the 60 Hz tick over all platforms at once (`simulation`, running the
pure batched stages of `pipeline`) and the fixed-rate loop that runs it (`tick_loop`), what a web
worker sees of a session in the core (`session_view`), ride playback clocks, real-time
recording, per-frame telemetry and its history, and the Moog state machines (the virtual
6DOF2000E base and the safe host), all driven by the caller's clock and with no sockets or GUI.
It may import nvmp.core and nvmp.formats, not nvmp.analysis (a sibling), nvmp.io, nvmp.web or
nvmp.cli.
"""
