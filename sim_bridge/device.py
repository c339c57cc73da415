"""Choosing the Vulkan device SAPIEN renders on: a GPU where there is one, else the CPU.

SAPIEN's default device search skips CPU devices, so the CPU (Mesa lavapipe) has to be named
explicitly as ``sapien.Device("cpu")``. Older lavapipe builds (Debian 12's Mesa 22) lack
``VK_KHR_external_semaphore_fd`` and cannot run SAPIEN; ``deploy/setup.sh`` installs a new one.
No environment variable is needed.

Also here, because they are per process: the picture formats, the derived ``flat`` camera
shader (:func:`shader_dir`) and a keeper scene that holds the compiled shader pipelines
(:func:`keep_pipelines_warm`), without which every new scene's first frame would cost
seconds of shader compilation on lavapipe.
"""

from __future__ import annotations

import atexit
import logging
import os
import shutil
import tempfile

import sapien

log = logging.getLogger(__name__)

PREFERENCES = ("auto", "cuda", "cpu")

INSTALL_HINT = (
    "install mesa-vulkan-drivers >= 24.3 (Vulkan on the CPU through lavapipe; on Debian 12 from "
    "bookworm-backports, as deploy/setup.sh does) or a GPU driver with Vulkan support"
)

_devices: dict[str, sapien.Device] = {}
_configured = False
_keepers: dict[tuple[str, str], tuple] = {}
_derived: dict[str, str] = {}

# "flat" is SAPIEN's "minimal" forward shader with Lambertian lights only, without image-based
# lighting and without its composite pass. Rendering on lavapipe is bound by per-pixel work:
# SAPIEN's default environment map adds nothing visible to these scenes but its texture
# lookups cost about 40 % of a frame, the specular (GGX) terms on these matte materials about
# 15 %, and with a black background the composite pass only copies the colour ("ColorRaw" is
# the image). Derived from the installed SAPIEN at run time.
_GGX = "  color += emission * ggx(NoL, NoV, NoH, VoH, roughness, fresnel)"
_FLAT_PATCHES = {
    "flat/gbuffer.frag": [(
        "  color += diffuseIBL(diffuseAlbedo, wnormal);\n"
        "  color += specularIBL(fresnel, roughness,\n"
        "                       wnormal,\n"
        "                       mat3(cameraBuffer.viewMatrixInverse) * camDir);\n",
        "",
    )],
    "common/lights.glsl": [(_GGX + ";\n", ""), (_GGX + " / d / d;\n", "")],
}
_FLAT_DROPPED = ("composite.vert", "composite0.frag")


def _configure_pictures() -> None:
    """Process-wide picture formats, set once before the first camera exists.

    Colour comes back as uint8 straight from the renderer: converting float32 RGBA on the CPU
    costs more than the whole lidar scan.
    """
    global _configured
    if not _configured:
        sapien.render.set_picture_format("Color", "r8g8b8a8unorm")
        sapien.render.set_picture_format("ColorRaw", "r8g8b8a8unorm")
        _configured = True


def _open(name: str) -> sapien.Device | None:
    # Device.can_render() reads False for lavapipe although it renders; creating a render
    # system is the test that counts (it starts the Vulkan context, once per process).
    try:
        device = sapien.Device(name)
        sapien.render.RenderSystem(device)
    except RuntimeError as exc:
        log.debug("no SAPIEN render device %r: %s", name, exc)
        return None
    return device


def render_device(prefer: str = "auto") -> sapien.Device:
    """The SAPIEN device to render on, cached per process.

    ``prefer``: ``"auto"`` (a CUDA GPU if SAPIEN finds one, else the CPU), ``"cuda"`` or
    ``"cpu"`` (only that one). Raises ``ValueError`` for an unknown preference and
    ``RuntimeError`` naming the package to install when no device can render.
    """
    if prefer not in PREFERENCES:
        raise ValueError(f"render device preference {prefer!r} is not one of {PREFERENCES}")
    if prefer in _devices:
        return _devices[prefer]
    order = ("cuda", "cpu") if prefer == "auto" else (prefer,)
    for name in order:
        device = _open(name)
        if device is not None:
            _configure_pictures()
            log.info("SAPIEN renders on %s", device.pci_string or name)
            _devices[prefer] = device
            return device
    raise RuntimeError(
        f"no Vulkan device SAPIEN can render on (tried {', '.join(order)}): {INSTALL_HINT}"
    )


def shader_dir(shader: str) -> str:
    """Absolute path of a camera shader: ``"flat"`` (module note), or one of SAPIEN's own
    (``"minimal"``, ``"default"``)."""
    if shader == "flat":
        return _flat_shader_dir()
    path = os.path.join(os.path.dirname(sapien.__file__), "vulkan_shader", shader)
    if not os.path.isfile(os.path.join(path, "gbuffer.vert")):
        raise ValueError(f"SAPIEN has no rasterising camera shader {shader!r} (looked in {path})")
    return path


def _flat_shader_dir() -> str:
    if "flat" in _derived:
        return _derived["flat"]
    src = os.path.join(os.path.dirname(sapien.__file__), "vulkan_shader")
    root = tempfile.mkdtemp(prefix="doorway-shaders-")
    atexit.register(shutil.rmtree, root, True)
    # The shaders include "../common/*.glsl", so the copy keeps SAPIEN's layout.
    shutil.copytree(os.path.join(src, "common"), os.path.join(root, "common"))
    shutil.copytree(os.path.join(src, "minimal"), os.path.join(root, "flat"))
    for name in _FLAT_DROPPED:
        os.remove(os.path.join(root, "flat", name))
    for name, patches in _FLAT_PATCHES.items():
        path = os.path.join(root, name)
        with open(path) as f:
            text = f.read()
        for old, new in patches:
            if old not in text:
                raise RuntimeError(
                    f"SAPIEN {sapien.__version__}'s minimal shader changed ({name}): "
                    "use CameraParams(shader='minimal') or update sim_bridge.device._FLAT_PATCHES"
                )
            text = text.replace(old, new)
        with open(path, "w") as f:
            f.write(text)
    _derived["flat"] = os.path.join(root, "flat")
    return _derived["flat"]


def keep_pipelines_warm(device: sapien.Device, shader: str) -> None:
    """Keep a tiny scene that has rendered once with ``shader`` alive for the whole process.

    SAPIEN drops its compiled shader pipelines when the last scene using them goes, and
    lavapipe takes seconds to compile them again: without a keeper every new scene's first
    picture costs that. Call before building scenes in a loop; idempotent.
    """
    key = (str(device.name), shader)
    if key in _keepers:
        return
    _configure_pictures()
    render_system = sapien.render.RenderSystem(device)
    scene = sapien.Scene([sapien.physx.PhysxCpuSystem(), render_system])
    scene.set_ambient_light([0.3, 0.3, 0.3])
    scene.add_directional_light([0.0, 0.6, -0.8], [1.0, 1.0, 1.0], shadow=False)
    camera = sapien.render.RenderCameraComponent(8, 8, shader_dir(shader))
    mount = sapien.Entity()
    mount.add_component(camera)
    scene.add_entity(mount)
    scene.update_render()
    camera.take_picture()
    # Reading a picture waits for the render; freeing a camera mid-render crashes SAPIEN.
    camera.get_picture(color_picture(shader))
    _keepers[key] = (scene, camera, mount, render_system)


def color_picture(shader: str) -> str:
    """Name of the picture holding the final colour image for ``shader``."""
    return "ColorRaw" if shader == "flat" else "Color"
