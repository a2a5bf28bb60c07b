"""Offline analysis of whole rides: the paper's Table 1 figures and envelope checks (with an
optional matplotlib plot, imported only when asked for) and synthetic sample rides. It may import
nvmp.core and nvmp.formats, not nvmp.sim (a sibling), nvmp.io, nvmp.web or nvmp.cli.
"""
