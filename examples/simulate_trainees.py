"""Two trainees' platforms stepped at 60 Hz without a browser: what `nvmp serve` does per frame.

One trainee presses `p` (pitch +0.05 rad); the other asks for a 0.25 m surge, beyond the legs, and
DOF scaling brings it back inside. Run: python examples/simulate_trainees.py
"""

from nvmp import default_platform
from nvmp.core.dofs import PITCH, SURGE
from nvmp.sim.simulation import Simulation

platform = default_platform()
simulation = Simulation(platform)
alice, bob = simulation.add(), simulation.add()
for _ in range(120):  # 2 s: both platforms rise from park to neutral
    simulation.step()

alice.press(PITCH, +1)
bob.set_dof(SURGE, 0.25)
for frame in range(1, 121):
    result = simulation.step()
    if frame % 30 == 0:
        a, b = result.reports
        print(
            f"t={frame / 60:.2f} s  alice pitch {a.dofs[PITCH]:+.4f} rad   "
            f"bob surge {b.dofs[SURGE]:+.4f} m, violated {b.violated}, cycles {b.cycles}, dml {b.dml:.2f}"
        )
print("bob's legs:", " ".join(f"{x:.4f}" for x in bob.last.lengths), "(limits 0.739 .. 1.019 m)")
print("legs out of range before scaling:", [platform.letters[i] for i in range(6) if bob.last.out_of_range[i]])
