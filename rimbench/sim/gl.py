"""Headless OpenGL backend selection.

MuJoCo reads MUJOCO_GL when it is first imported, so rimbench picks the backend at its own
import, before mujoco: the user's MUJOCO_GL if set, else EGL (Mesa's llvmpipe works without
a GPU or display), else OSMesa. The probe only loads the libraries and asks EGL for a
display: cheap, and it keeps a machine without EGL from failing later with a vague error.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import sys

INSTALL_HINT = ("install Mesa's EGL (Debian: apt-get install libegl1 libgl1-mesa-dri) or "
                "OSMesa (apt-get install libosmesa6), or set MUJOCO_GL")


def _egl_works() -> bool:
    """True if an EGL device display initialises (what mujoco.egl uses: no X server)."""
    try:
        egl = ctypes.CDLL("libEGL.so.1")
    except OSError:
        return False
    egl.eglGetProcAddress.restype = ctypes.c_void_p
    egl.eglGetProcAddress.argtypes = [ctypes.c_char_p]
    egl.eglInitialize.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p]
    query_address = egl.eglGetProcAddress(b"eglQueryDevicesEXT")
    display_address = egl.eglGetProcAddress(b"eglGetPlatformDisplayEXT")
    if not query_address or not display_address:
        return False
    query_devices = ctypes.CFUNCTYPE(ctypes.c_uint, ctypes.c_int, ctypes.POINTER(ctypes.c_void_p),
                                     ctypes.POINTER(ctypes.c_int))(query_address)
    platform_display = ctypes.CFUNCTYPE(ctypes.c_void_p, ctypes.c_uint, ctypes.c_void_p,
                                        ctypes.c_void_p)(display_address)
    devices, count = (ctypes.c_void_p * 16)(), ctypes.c_int(0)
    if not query_devices(16, devices, ctypes.byref(count)):
        return False
    egl_platform_device = 0x313F
    for device in devices[:count.value]:
        display = platform_display(egl_platform_device, device, None)
        if display and egl.eglInitialize(display, None, None):
            return True
    return False


def _osmesa_works() -> bool:
    name = ctypes.util.find_library("OSMesa")
    if not name:
        return False
    try:
        ctypes.CDLL(name)
    except OSError:
        return False
    return True


def select_backend() -> str | None:
    """Set MUJOCO_GL (and PYOPENGL_PLATFORM) if unset; return the backend, None if none works."""
    chosen = os.environ.get("MUJOCO_GL")
    if chosen:
        return chosen
    if "mujoco" in sys.modules:  # too late to choose; mujoco keeps what it found
        return None
    for backend, works in (("egl", _egl_works), ("osmesa", _osmesa_works)):
        if works():
            os.environ["MUJOCO_GL"] = backend
            os.environ.setdefault("PYOPENGL_PLATFORM", backend)
            return backend
    return None
