"""One trainee's 3D scene in viser: built once per tab, then two messages per moving frame.

Scene tree (names are part of the contract with the load benchmark and the browser tests):

    /base, /base_joints, /computer, /axes, /grid,     static (base frame)
    /labels/A..F                                      leg labels beside the base joints
    /platform                                         flying frame + top joints + cabin: ONE
                                                      batched GLB with a single instance
    /platform_bare                                    the same without the cabin (hidden unless
                                                      the cabin is switched off)
    /legs                                             ONE batched mesh: 6 cylinders + 6 pistons

Per moving frame the scene queues exactly two messages: one SceneNodeUpdate of the visible
flying frame's instance pose and one of the legs' twelve instance poses. (A plain scene node
needs separate position and orientation messages; a one-instance batched GLB moves with one.)
Two is the least viser 1.1.1 allows: it has no message that moves two nodes, the legs run
between the base and the flying frame so they cannot ride on it, and one batched node draws one
geometry (a cylinder, or one GLB) for all its instances, one colour per instance. The poses go
as float32 (what viser draws), and the flying frame's position or orientation only when it
changed (a pure heave, park and neutral moves, keeps its orientation). They are queued directly
(viser's public setters cost ~40 us each, half of it an np.allclose, and at 30 tabs that cost
decides whether 60 Hz holds: ../shared/reference/viser-notes.md); viser is pinned exactly, so
the message classes are stable. Colours and the background are sent only when they change.
"""

from __future__ import annotations

import functools

import numpy as np
import viser

from nvmp.core.platform import Platform
from nvmp.core.scene_pose import leg_scales
from nvmp.io.meshes import floor_height, leg_dimensions, unit_cylinder
from nvmp.web.viser_adapter import DirectPoses, queue_background, queue_node_update, solid_png

BACKGROUND_BLUE = (38, 74, 128)  # the paper's default blue
BACKGROUND_DANGER = (170, 24, 24)  # the paper's "danger" red
CYLINDER_GREY = (70, 74, 82)
PISTON_STEEL = (205, 210, 218)
LEG_RED = (230, 30, 30)
OPTIONAL_PARTS = ("cabin", "computer", "axes", "labels", "grid")
IDENTITY_WXYZ = np.array([[1.0, 0.0, 0.0, 0.0]])


@functools.cache
def _solid_png(rgb: tuple[int, int, int]) -> bytes:
    """A tiny solid image as PNG, encoded once per colour: the demo ride flips the danger
    background of every tab now and then, and encoding it each time was ~2 % of the server's
    samples at 30 tabs."""
    return solid_png(rgb)


class PlatformScene:
    """The scene of one client; `update` sends one frame's pose, colours and background."""

    def __init__(self, client: viser.ClientHandle, platform: Platform, parts: dict[str, bytes]) -> None:
        self.client = client
        self.direct: DirectPoses | None = None  # set by the server once the scene is built
        scene = client.scene
        self._scene = scene
        self._legs_color_state: bytes | None = None
        self._danger: bool | None = None

        scene.add_glb("/base", parts["base"])
        scene.add_glb("/base_joints", parts["base_joints"])
        self.optional: dict[str, viser.SceneNodeHandle] = {}
        self.optional["computer"] = scene.add_glb("/computer", parts["computer"])
        self.optional["axes"] = scene.add_frame("/axes", axes_length=0.4, axes_radius=0.008)
        floor = (0.0, 0.0, floor_height(platform) - 0.001)
        self.optional["grid"] = scene.add_grid(
            "/grid", width=4.0, height=4.0, plane="xy", position=floor, cell_color=(120, 130, 150)
        )
        # The flying frame, with and without its cabin; only the visible one is moved.
        self._frames = {
            True: scene.add_batched_glb(
                "/platform", parts["platform_cabin"], IDENTITY_WXYZ, np.zeros((1, 3)), lod="off"
            ),
            False: scene.add_batched_glb(
                "/platform_bare", parts["platform"], IDENTITY_WXYZ, np.zeros((1, 3)), lod="off", visible=False
            ),
        }
        self._cabin = True
        self._frame_pose: tuple[np.ndarray, np.ndarray] | None = None
        self._frame_sent: dict[str, tuple[bytes, bytes]] = {}  # node -> the float32 pose it shows, as bytes
        labels = scene.add_frame("/labels", show_axes=False)
        self.optional["labels"] = labels
        for letter, a in zip(platform.letters, platform.base_joints, strict=True):
            outward = a[:2] / max(float(np.linalg.norm(a[:2])), 1e-9) * 0.12
            scene.add_label(f"/labels/{letter}", letter, position=(a[0] + outward[0], a[1] + outward[1], 0.12))

        dims = leg_dimensions(platform)
        cylinder = unit_cylinder()
        self._base_colors = np.array([CYLINDER_GREY] * 6 + [PISTON_STEEL] * 6, dtype=np.uint8)
        self.legs = scene.add_batched_meshes_simple(
            "/legs",
            vertices=cylinder.vertices,
            faces=cylinder.faces,
            batched_wxyzs=np.tile([1.0, 0.0, 0.0, 0.0], (12, 1)),
            batched_positions=np.zeros((12, 3)),
            batched_scales=leg_scales(
                dims.cylinder_length, dims.cylinder_radius, dims.piston_length, dims.piston_radius
            ),
            batched_colors=self._base_colors,
            lod="off",
        )
        self.set_background(False)

    def set_visible(self, part: str, visible: bool) -> None:
        if part != "cabin":
            self.optional[part].visible = visible
            return
        if visible == self._cabin:
            return
        # Bring the frame about to appear to the current pose first, then swap.
        if self._frame_pose is not None:
            self._queue_frame(self._frames[visible].name, *self._frame_pose, via_viser=True)  # a GUI thread
        self._frames[visible].visible = True
        self._frames[not visible].visible = False
        self._cabin = visible

    def _queue(self, name: str, updates: dict, via_viser: bool = False) -> None:
        """A per-frame pose update: straight to the tab's websocket when `direct` is ready, else
        through viser's buffer."""
        direct = self.direct
        if direct is not None and not via_viser and direct.ready:
            direct.add(name, updates)
        else:
            queue_node_update(self._scene, name, updates)
            if direct is not None:
                direct.armed()  # no direct pose may overtake this one while viser has not sent it

    def _queue_frame(self, name: str, position: np.ndarray, wxyz: np.ndarray, via_viser: bool = False) -> None:
        """The frame's instance pose; a field equal (in float32) to what the node shows is left out."""
        position = position.astype(np.float32).reshape(1, 3)
        wxyz = wxyz.astype(np.float32).reshape(1, 4)
        # Compared as bytes: np.array_equal's checks cost more than the 28 bytes compared.
        key = (position.tobytes(), wxyz.tobytes())
        sent = self._frame_sent.get(name)
        updates = {}
        if sent is None or sent[0] != key[0]:
            updates["batched_positions"] = position
        if sent is None or sent[1] != key[1]:
            updates["batched_wxyzs"] = wxyz
        if updates:
            self._frame_sent[name] = key
            self._queue(name, updates, via_viser)

    def set_background(self, danger: bool) -> None:
        if danger != self._danger:
            self._danger = danger
            # The message set_background_image(image, format="png") would queue, minus the encoding.
            queue_background(self._scene, _solid_png(BACKGROUND_DANGER if danger else BACKGROUND_BLUE))

    def update(
        self,
        frame_position: np.ndarray,
        frame_wxyz: np.ndarray,
        leg_positions: np.ndarray,
        leg_wxyzs: np.ndarray,
        red_legs: np.ndarray | None,
        danger: bool,
        moved: bool,
    ) -> None:
        """Queue this frame's messages (the caller wraps all clients' updates in client.atomic())."""
        if moved:
            self._frame_pose = (frame_position, frame_wxyz)
            self._queue_frame(self._frames[self._cabin].name, frame_position, frame_wxyz)
            self._queue(
                "/legs",
                {"batched_positions": leg_positions.astype(np.float32), "batched_wxyzs": leg_wxyzs.astype(np.float32)},
            )
        state = red_legs.tobytes() if red_legs is not None else None
        if state != self._legs_color_state:
            self._legs_color_state = state
            colors = self._base_colors.copy()
            if red_legs is not None:
                colors[:6][red_legs] = LEG_RED
                colors[6:][red_legs] = LEG_RED
            queue_node_update(self._scene, "/legs", {"batched_colors": colors})
        self.set_background(danger)
