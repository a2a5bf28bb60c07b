"""How a joystick mapping turns axis values into target poses, without any device.

Run: .venv/bin/python examples/joystick_mapping.py
"""

from nvmp import default_platform
from nvmp.core.dofs import DOF_NAMES
from nvmp.formats.joystick_mapping import PRESETS, JoystickCommand, dumps_mapping

platform = default_platform()
wheel = PRESETS["Wheel and pedals"]
command = JoystickCommand(platform, wheel)
# Steering half right, throttle fully pressed, brake released (pedals rest at -1).
target = command.update((0.5, 1.0, -1.0), dt=1 / 60)
print("target pose:", ", ".join(f"{n} {v:+.3f}" for n, v in zip(DOF_NAMES, target, strict=True)))
print("\nthe mapping as its file:\n")
print(dumps_mapping(wheel))
