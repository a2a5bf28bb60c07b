"""Test fixture: SDL2 virtual joysticks through ctypes, on the SDL2 library pygame itself loaded.

SDL >= 2.24's virtual joystick API gives real hot-plug: attaching posts JOYDEVICEADDED, detaching
recentres the device and posts JOYDEVICEREMOVED, and every attach gets a new instance id. No
/dev/uinput needed. Call everything from the thread that runs pygame/SDL, after
`pygame.joystick.init()` (e.g. after creating a `PygameBackend`).

Facts checked on pygame 2.6.1 / SDL 2.28.4:
- `SDL_JoystickAttachVirtualEx` with a `SDL_VirtualJoystickDesc` sets the device name (and the GUID
  is derived from it); plain `SDL_JoystickAttachVirtual` always names it "Virtual Joystick".
- Type GAMECONTROLLER (1) makes SDL start the trigger axes (4, 5) at -1; UNKNOWN (0) starts all at 0.
- Values set here only reach readers after an SDL update (SDL_JoystickUpdate, run by the event pump).
- `pygame.joystick.quit()` (SDL_JoystickQuit) destroys all virtual devices, without REMOVED events.
"""

from __future__ import annotations

import ctypes
import glob
import os
import re

SDL_INIT_JOYSTICK = 0x00000200
SDL_JOYSTICK_TYPE_UNKNOWN = 0
SDL_JOYSTICK_TYPE_GAMECONTROLLER = 1
SDL_VIRTUAL_JOYSTICK_DESC_VERSION = 1

# libSDL2-2.0.so.0 (system) or libSDL2-2-<hash>.0.so.0.2800.4 (auditwheel); not libSDL2_image & co.
_SDL2_NAME = re.compile(r"^libSDL2(-[0-9]|\.so)")

_u16 = ctypes.c_uint16


class SDL_VirtualJoystickDesc(ctypes.Structure):  # noqa: N801 - SDL's own name
    """SDL 2.24+ (SDL_joystick.h), version 1 of the struct."""

    _fields_ = [
        ("version", _u16),
        ("type", _u16),
        ("naxes", _u16),
        ("nbuttons", _u16),
        ("nhats", _u16),
        ("vendor_id", _u16),
        ("product_id", _u16),
        ("padding", _u16),
        ("button_mask", ctypes.c_uint32),
        ("axis_mask", ctypes.c_uint32),
        ("name", ctypes.c_char_p),
        ("userdata", ctypes.c_void_p),
        # Callbacks (Update, SetPlayerIndex, Rumble, RumbleTriggers, SetLED, SendEffect): all NULL.
        ("Update", ctypes.c_void_p),
        ("SetPlayerIndex", ctypes.c_void_p),
        ("Rumble", ctypes.c_void_p),
        ("RumbleTriggers", ctypes.c_void_p),
        ("SetLED", ctypes.c_void_p),
        ("SendEffect", ctypes.c_void_p),
    ]


class _SDLVersion(ctypes.Structure):
    _fields_ = [("major", ctypes.c_uint8), ("minor", ctypes.c_uint8), ("patch", ctypes.c_uint8)]


_sdl: ctypes.CDLL | None = None


def sdl_library_path() -> str:
    """Path of the SDL2 library pygame is using: from this process's maps, else the wheel's copy."""
    import pygame  # noqa: F401 - loading pygame maps its SDL2 into the process

    candidates: list[str] = []
    try:
        with open("/proc/self/maps", encoding="utf-8") as maps:
            for line in maps:
                parts = line.split(maxsplit=5)
                if len(parts) == 6 and _SDL2_NAME.match(os.path.basename(parts[5].strip())):
                    path = parts[5].strip()
                    if path not in candidates:
                        candidates.append(path)
    except OSError:
        pass
    if not candidates:
        pkg = os.path.dirname(pygame.__file__)
        for pattern in ("pygame.libs/libSDL2*.so*", "pygame/libSDL2*.so*", "pygame*/libSDL2*.so*"):
            candidates += [
                p
                for p in glob.glob(os.path.join(os.path.dirname(pkg), pattern))
                if _SDL2_NAME.match(os.path.basename(p))
            ]
    if not candidates:
        raise RuntimeError("cannot find the SDL2 library loaded by pygame")
    # If a system SDL2 is mapped too, the one inside pygame's wheel is the one pygame calls.
    candidates.sort(key=lambda p: "pygame" not in p)
    return candidates[0]


def sdl() -> ctypes.CDLL:
    """The SDL2 library (dlopen of an already-loaded path returns the same handle), prototypes set."""
    global _sdl
    if _sdl is not None:
        return _sdl
    import pygame

    lib = ctypes.CDLL(sdl_library_path())
    c_int, ptr = ctypes.c_int, ctypes.c_void_p
    protos = {
        "SDL_GetError": (ctypes.c_char_p, []),
        "SDL_GetVersion": (None, [ctypes.POINTER(_SDLVersion)]),
        "SDL_WasInit": (ctypes.c_uint32, [ctypes.c_uint32]),
        "SDL_NumJoysticks": (c_int, []),
        "SDL_JoystickGetDeviceInstanceID": (ctypes.c_int32, [c_int]),
        "SDL_JoystickIsVirtual": (c_int, [c_int]),
        "SDL_JoystickAttachVirtual": (c_int, [c_int, c_int, c_int, c_int]),
        "SDL_JoystickAttachVirtualEx": (c_int, [ctypes.POINTER(SDL_VirtualJoystickDesc)]),
        "SDL_JoystickDetachVirtual": (c_int, [c_int]),
        "SDL_JoystickOpen": (ptr, [c_int]),
        "SDL_JoystickClose": (None, [ptr]),
        "SDL_JoystickFromInstanceID": (ptr, [ctypes.c_int32]),
        "SDL_JoystickSetVirtualAxis": (c_int, [ptr, c_int, ctypes.c_int16]),
        "SDL_JoystickSetVirtualButton": (c_int, [ptr, c_int, ctypes.c_uint8]),
        "SDL_JoystickSetVirtualHat": (c_int, [ptr, c_int, ctypes.c_uint8]),
    }
    for name, (restype, argtypes) in protos.items():
        fn = getattr(lib, name)
        fn.restype, fn.argtypes = restype, argtypes
    version = _SDLVersion()
    lib.SDL_GetVersion(ctypes.byref(version))
    if (version.major, version.minor, version.patch) != tuple(pygame.get_sdl_version()):
        raise RuntimeError(
            f"{lib._name} is SDL {version.major}.{version.minor}.{version.patch}, "
            f"pygame uses {pygame.get_sdl_version()}"
        )
    _sdl = lib
    return lib


def _error(what: str) -> RuntimeError:
    return RuntimeError(f"{what}: {sdl().SDL_GetError().decode(errors='replace')}")


def axis_to_sint16(value: float) -> int:
    """[-1, 1] -> SDL's Sint16; x32768 because pygame reads back raw / 32768 (1.0 -> 32767)."""
    return max(-32768, min(32767, round(float(value) * 32768)))


_attached: list[VirtualJoystick] = []


class VirtualJoystick:
    """One virtual device: attach, move axes, press buttons, detach (= unplug)."""

    def __init__(self) -> None:
        self.instance_id: int | None = None
        self._handle: int | None = None
        self._desc: SDL_VirtualJoystickDesc | None = None  # kept alive while attached (holds the name)

    def attach(
        self, name: str, axes: int, buttons: int, hats: int = 0, joystick_type: int = SDL_JOYSTICK_TYPE_UNKNOWN
    ) -> int:
        """Plug it in; returns its device index (valid now only: indices shift on unplugs)."""
        if self.instance_id is not None:
            raise RuntimeError("already attached")
        lib = sdl()
        if not lib.SDL_WasInit(SDL_INIT_JOYSTICK):
            raise RuntimeError("SDL joystick subsystem not initialised (call pygame.joystick.init() first)")
        self._desc = SDL_VirtualJoystickDesc(
            version=SDL_VIRTUAL_JOYSTICK_DESC_VERSION,
            type=joystick_type,
            naxes=axes,
            nbuttons=buttons,
            nhats=hats,
            name=name.encode(),
        )
        index = lib.SDL_JoystickAttachVirtualEx(ctypes.byref(self._desc))
        if index < 0:
            raise _error("SDL_JoystickAttachVirtualEx")
        self.instance_id = lib.SDL_JoystickGetDeviceInstanceID(index)
        # Our own reference (SDL refcounts opens): pygame opens and closes its handle independently.
        handle = lib.SDL_JoystickOpen(index)
        if not handle:
            lib.SDL_JoystickDetachVirtual(index)
            self.instance_id = None
            raise _error("SDL_JoystickOpen")
        self._handle = handle
        _attached.append(self)
        return index

    @property
    def attached(self) -> bool:
        return self.instance_id is not None and self.device_index() is not None

    def device_index(self) -> int | None:
        """Current device index of this virtual device, or None if it is gone."""
        lib = sdl()
        if self.instance_id is None or not lib.SDL_WasInit(SDL_INIT_JOYSTICK):
            return None
        for index in range(lib.SDL_NumJoysticks()):
            if lib.SDL_JoystickGetDeviceInstanceID(index) == self.instance_id and lib.SDL_JoystickIsVirtual(index):
                return index
        return None

    def _live_handle(self) -> int:
        # SDL_JoystickQuit frees every joystick: only use our pointer while SDL still lists it as open.
        if self._handle is None or self.instance_id is None:
            raise RuntimeError("virtual joystick not attached")
        if sdl().SDL_JoystickFromInstanceID(self.instance_id) != self._handle:
            self._handle = None
            raise RuntimeError("virtual joystick is gone (SDL joystick subsystem was shut down)")
        return self._handle

    def set_axis(self, axis: int, value: float) -> None:
        """Axis to value in [-1, 1]; seen by readers after the next SDL update (event pump)."""
        if sdl().SDL_JoystickSetVirtualAxis(self._live_handle(), axis, axis_to_sint16(value)) < 0:
            raise _error("SDL_JoystickSetVirtualAxis")

    def set_button(self, button: int, pressed: bool) -> None:
        if sdl().SDL_JoystickSetVirtualButton(self._live_handle(), button, 1 if pressed else 0) < 0:
            raise _error("SDL_JoystickSetVirtualButton")

    def set_hat(self, hat: int, value: int) -> None:
        """value: SDL_HAT_* bits (UP=1, RIGHT=2, DOWN=4, LEFT=8; 0 centred)."""
        if sdl().SDL_JoystickSetVirtualHat(self._live_handle(), hat, value) < 0:
            raise _error("SDL_JoystickSetVirtualHat")

    def detach(self) -> None:
        """Unplug. Idempotent; harmless if SDL's joystick subsystem was shut down meanwhile."""
        if self.instance_id is None:
            return
        lib = sdl()
        if self._handle is not None and lib.SDL_JoystickFromInstanceID(self.instance_id) == self._handle:
            lib.SDL_JoystickClose(self._handle)
        self._handle = None
        index = self.device_index()
        if index is not None and lib.SDL_JoystickDetachVirtual(index) < 0:
            raise _error("SDL_JoystickDetachVirtual")
        self.instance_id = None
        self._desc = None
        if self in _attached:
            _attached.remove(self)

    def __enter__(self) -> VirtualJoystick:
        return self

    def __exit__(self, *exc: object) -> None:
        self.detach()


def detach_all() -> None:
    """Unplug every virtual device this module attached (fixture teardown)."""
    for joystick in list(_attached):
        joystick.detach()
