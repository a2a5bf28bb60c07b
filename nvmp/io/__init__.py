"""The outside world: UDP sockets and the three network roles (virtual Moog base, network input,
host output), the joystick service thread and its pygame/SDL2 backend, worker processes for heavy
jobs, the real-time core process (`rt_core`) and its ZeroMQ link to the web workers
(`core_link`), giving freed heap back to the system, and the 3D model's GLB files (built with
trimesh, cached on disk). Only this layer opens sockets and only its joystick_pygame imports
pygame. It may import nvmp.sim, nvmp.analysis, nvmp.formats and nvmp.core, never nvmp.web or
nvmp.cli.
"""
