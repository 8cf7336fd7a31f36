"""Headless pyrender (OpenGL through EGL) backend of the `Renderer` protocol.

The world frame of the scene is the OpenCV camera frame: the camera node has the pose
`diag(1, -1, -1, 1)` (OpenGL looks down -z with y up) and each mesh node the pose `T_m2c`.

GL state lives once per process (`_GLContext`), never on a renderer instance: the EGL context
is created on the first render, so renderers can be pickled to DataLoader workers and DDP
ranks; each mesh is uploaded once and afterwards only shown or hidden.
"""

from __future__ import annotations

import importlib.util
import os
import threading
from dataclasses import dataclass
from typing import Mapping, Sequence

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
# Mesa's llvmpipe threads do not survive fork(): with them a DataLoader worker forked after the
# parent's first render hangs in its own first render. Single-threaded llvmpipe must be chosen
# before any GL context of the process exists, so it is set on import.
os.environ.setdefault("LP_NUM_THREADS", "0")

import numpy as np  # noqa: E402
import pyrender  # noqa: E402
import torch  # noqa: E402
import trimesh  # noqa: E402
from OpenGL import GL  # noqa: E402
from torch import Tensor  # noqa: E402

from rnnpose.render.base import Lighting, LightSample, RenderOutput  # noqa: E402

# OpenCV camera -> OpenGL camera (y and z flipped).
CV_TO_GL = np.diag([1.0, -1.0, -1.0, 1.0])


def egl_device_id(env: Mapping[str, str], num_devices: int) -> int:
    """EGL device for this process: `EGL_DEVICE_ID` if set, else the GPU of `LOCAL_RANK`.

    The rank indexes `CUDA_VISIBLE_DEVICES` when that lists physical ids, because EGL enumerates
    all GPUs of the machine while CUDA sees only the visible ones. Wraps around the available
    devices so that several CPU ranks share Mesa's single software device.
    """
    if "EGL_DEVICE_ID" in env:
        return int(env["EGL_DEVICE_ID"])
    rank = int(env.get("LOCAL_RANK", 0))
    visible = [d.strip() for d in env.get("CUDA_VISIBLE_DEVICES", "").split(",") if d.strip()]
    device = int(visible[rank]) if rank < len(visible) and all(d.isdigit() for d in visible) else rank
    return device % max(num_devices, 1)


class _SingleSampleRenderer(pyrender.Renderer):
    """pyrender's renderer without its 4x MSAA framebuffer.

    With MSAA, depth is resolved by copying one sample (Mesa: sample 0, off the pixel centre by
    (-0.125, +0.375) px), so depth and mask would not sample the pixel centres that K describes.
    """

    def _configure_main_framebuffer(self) -> None:
        stale = self._main_fb is None or self._main_fb_dims != (self.viewport_width,
                                                                self.viewport_height)
        super()._configure_main_framebuffer()
        if stale:
            w, h = self._main_fb_dims
            GL.glBindRenderbuffer(GL.GL_RENDERBUFFER, self._main_cb_ms)
            GL.glRenderbufferStorageMultisample(GL.GL_RENDERBUFFER, 0, GL.GL_RGBA, w, h)
            GL.glBindRenderbuffer(GL.GL_RENDERBUFFER, self._main_db_ms)
            GL.glRenderbufferStorageMultisample(GL.GL_RENDERBUFFER, 0, GL.GL_DEPTH_COMPONENT24, w, h)


def _srgb_to_linear_power(colors: np.ndarray) -> np.ndarray:
    # pyrender's shader multiplies by vertex colours in linear space and writes pow(c, 1/2.2).
    return (colors.astype(np.float64) / 255.0) ** 2.2


def to_pyrender_mesh(name: str, mesh: trimesh.Trimesh) -> pyrender.Mesh:
    """A pyrender mesh with the colours of `mesh` (vertex, face colours or a texture image).

    Under `Lighting(ambient=1, camera_light=0)` the render reproduces the stored colours.
    Raises ValueError / TypeError naming the object when the mesh cannot be rendered.
    """
    if not isinstance(mesh, trimesh.Trimesh):
        raise TypeError(f"object {name!r}: mesh must be a trimesh.Trimesh, got {type(mesh).__name__}"
                        " (concatenate a trimesh.Scene with scene.to_geometry())")
    if len(mesh.faces) == 0 or len(mesh.vertices) == 0:
        raise ValueError(f"object {name!r}: mesh has {len(mesh.vertices)} vertices and "
                         f"{len(mesh.faces)} faces; cannot render an empty mesh")
    if not np.isfinite(mesh.vertices).all():
        raise ValueError(f"object {name!r}: mesh has non-finite vertices")

    visual = mesh.visual
    material = pyrender.MetallicRoughnessMaterial(
        alphaMode="OPAQUE", baseColorFactor=[0.5, 0.5, 0.5, 1.0], metallicFactor=0.2,
        roughnessFactor=0.8)
    positions, normals, indices = mesh.vertices, mesh.vertex_normals, mesh.faces
    colors = texcoords = None
    if visual.kind == "texture" and getattr(visual, "uv", None) is not None:
        texcoords = visual.uv
        mat = visual.material
        if isinstance(mat, trimesh.visual.material.PBRMaterial):
            image, factor = mat.baseColorTexture, mat.baseColorFactor
        else:  # trimesh's SimpleMaterial keeps a default grey `diffuse` that would dim the image
            image, factor = getattr(mat, "image", None), None
        if image is not None:
            material.baseColorTexture = image
            material.baseColorFactor = [1.0, 1.0, 1.0, 1.0] if factor is None else factor
    elif visual.kind == "vertex":
        colors = _srgb_to_linear_power(visual.vertex_colors)
        material.baseColorFactor = [1.0, 1.0, 1.0, 1.0]
    elif visual.kind == "face":
        # Flat shading: each face gets its own three vertices.
        positions = mesh.vertices[mesh.faces].reshape(-1, 3)
        normals = np.repeat(mesh.face_normals, 3, axis=0)
        colors = np.repeat(_srgb_to_linear_power(visual.face_colors), 3, axis=0)
        indices = None
        material.baseColorFactor = [1.0, 1.0, 1.0, 1.0]
    primitive = pyrender.Primitive(
        positions=positions, normals=normals, texcoord_0=texcoords, color_0=colors,
        indices=indices, material=material, mode=pyrender.constants.GLTF.TRIANGLES)
    return pyrender.Mesh(primitives=[primitive], name=name)


def _light_pose(direction: np.ndarray) -> np.ndarray:
    """4 x 4 pose whose -z axis (where pyrender lights shine) is `direction` (3, unit)."""
    z = -direction
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    pose = np.eye(4)
    pose[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)
    return pose


@dataclass
class _CachedMesh:
    node: pyrender.Node
    mesh: trimesh.Trimesh  # kept alive so that its id() in the cache key is never reused


def load_llvm_users_first() -> None:
    """Import triton, which torch loads lazily (the first optimiser step imports `torch._dynamo`),
    before the first EGL context loads Mesa's LLVM: with PyPI's CUDA build of torch on a machine
    without a GPU, triton imported after a Mesa render crashed the process (segmentation fault).
    Nothing to do where triton is not installed (torch's CPU builds)."""
    if importlib.util.find_spec("triton") is None:
        return
    import torch._dynamo  # noqa: F401  (what the optimiser imports; it loads triton)

    try:
        import triton  # noqa: F401
    except ImportError:  # a triton that does not import is torch's to report, when it needs it
        pass


class _GLContext:
    """The process's EGL context, one offscreen framebuffer (resized on demand) and one scene."""

    def __init__(self) -> None:
        load_llvm_users_first()
        if os.environ.get("PYOPENGL_PLATFORM") == "egl" and "EGL_DEVICE_ID" not in os.environ:
            from pyrender.platforms import egl
            os.environ["EGL_DEVICE_ID"] = str(egl_device_id(os.environ, len(egl.query_devices())))
        self.pid = os.getpid()
        self.lock = threading.Lock()
        self.offscreen = pyrender.OffscreenRenderer(1, 1)
        self.offscreen._renderer = _SingleSampleRenderer(1, 1)  # holds no GL objects yet
        self.scene = pyrender.Scene(bg_color=[0.0, 0.0, 0.0, 0.0], ambient_light=[0.0] * 3)
        self.camera = pyrender.IntrinsicsCamera(1.0, 1.0, 0.0, 0.0)
        self.scene.add(self.camera, pose=CV_TO_GL)
        self.meshes: dict[tuple[str, int], _CachedMesh] = {}
        self.shown: pyrender.Node | None = None
        self.lights: list[pyrender.Node] = []

    def show(self, obj) -> pyrender.Node:
        key = (obj.name, id(obj.mesh))
        if key not in self.meshes:
            mesh = to_pyrender_mesh(obj.name, obj.mesh)
            self.meshes[key] = _CachedMesh(self.scene.add(mesh, name=obj.name), obj.mesh)
        node = self.meshes[key].node
        if self.shown is not node:
            if self.shown is not None:
                self.shown.mesh.is_visible = False
            node.mesh.is_visible = True
            self.shown = node
        return node

    def set_lights(self, lights: LightSample) -> None:
        for node in self.lights:
            self.scene.remove_node(node)
        self.lights = []
        self.scene.ambient_light = np.full(3, lights.ambient)
        white = np.ones((len(lights.directions) + len(lights.positions), 3))
        colours = white if lights.direction_colour is None else torch.cat(
            [lights.direction_colour, lights.point_colour]).numpy()
        for d, i, c in zip(lights.directions.numpy(), lights.direction_intensity.tolist(), colours):
            light = pyrender.DirectionalLight(color=c, intensity=i)
            self.lights.append(self.scene.add(light, pose=_light_pose(d)))
        for p, i, c in zip(lights.positions.numpy(), lights.point_intensity.tolist(), colours[len(lights.directions):]):
            pose = np.eye(4)
            pose[:3, 3] = p
            self.lights.append(self.scene.add(pyrender.PointLight(color=c, intensity=i), pose=pose))

    def delete(self) -> None:
        self.offscreen.delete()


_CONTEXT: _GLContext | None = None
# Contexts inherited through fork() belong to the parent. They stay referenced forever, since
# pyrender's __del__ would eglTerminate the display that the child's own context shares.
_INHERITED: list[_GLContext] = []


def _context() -> _GLContext:
    global _CONTEXT
    if _CONTEXT is not None and _CONTEXT.pid != os.getpid():
        _INHERITED.append(_CONTEXT)
        _CONTEXT = None
    if _CONTEXT is None:
        _CONTEXT = _GLContext()
    return _CONTEXT


class PyrenderRenderer:
    """Renders RGB, depth and mask of one object per sample at the crop's size and intrinsics.

    lighting: `Lighting` (default: deterministic ambient + camera light);
    znear, zfar: clipping planes in metres (depth precision ~ z^2 / znear * 2^-24);
    cull_faces: skip back faces (off, so that open meshes have no holes).

    The image matches OpenCV projection with K exactly: pixel (u, v) of the output sees the ray
    through K^-1 (u, v, 1); pyrender's IntrinsicsCamera is off by half a pixel (its pixel centres
    sit at (u + 0.5, v + 0.5)), so the principal point is shifted by +0.5 px here. Samples with
    nothing in view have an empty mask (`RenderOutput.visible` is False).

    Processes: the EGL device is `EGL_DEVICE_ID`, else the GPU of `LOCAL_RANK` (see
    `egl_device_id`), fixed when the process's context is created. On Mesa the context runs
    llvmpipe single-threaded (`LP_NUM_THREADS=0` unless set), which lets DataLoader workers fork
    after the parent has rendered; NVIDIA's EGL gives no such guarantee, so on GPUs use the
    "spawn" or "forkserver" start method if the main process renders too.
    """

    def __init__(self, lighting: Lighting | None = None, znear: float = 0.05, zfar: float = 100.0,
                 cull_faces: bool = False) -> None:
        if not 0 < znear < zfar:
            raise ValueError(f"need 0 < znear < zfar, got znear={znear}, zfar={zfar}")
        self.lighting = Lighting() if lighting is None else lighting
        self.znear, self.zfar, self.cull_faces = float(znear), float(zfar), bool(cull_faces)
        self._generator: torch.Generator | None = None

    def __getstate__(self) -> dict:
        # Only configuration travels; the GL context and mesh cache are per process anyway,
        # and the generator restarts from `lighting.seed` in the new process.
        state = self.__dict__.copy()
        state["_generator"] = None
        return state

    def _default_generator(self) -> torch.Generator | None:
        if self.lighting.seed is not None and self._generator is None:
            self._generator = torch.Generator().manual_seed(self.lighting.seed)
        return self._generator

    @torch.no_grad()
    def render(self, objects: Sequence, T_m2c: Tensor, K: Tensor, size: tuple[int, int],
               generator: torch.Generator | None = None) -> RenderOutput:
        """objects: B models with `.name` and `.mesh` (trimesh, metres); T_m2c: B x 4 x 4;
        K: B x 3 x 3; size: (H, W); generator: overrides the lighting's randomness.

        Returns a `RenderOutput` on T_m2c's device: rgb B x 3 x H x W, depth B x H x W, mask B x H x W.
        """
        H, W = (int(s) for s in size)
        B = len(objects)
        if H <= 0 or W <= 0:
            raise ValueError(f"size must be positive (H, W), got {size}")
        if T_m2c.shape != (B, 4, 4) or K.shape != (B, 3, 3):
            raise ValueError(f"{B} objects need T_m2c B x 4 x 4 and K B x 3 x 3, "
                             f"got {tuple(T_m2c.shape)} and {tuple(K.shape)}")
        poses = T_m2c.detach().to("cpu", torch.float64).numpy()
        intrinsics = K.detach().to("cpu", torch.float64).numpy()
        for b, obj in enumerate(objects):
            if not np.isfinite(poses[b]).all():
                raise ValueError(f"sample {b} (object {obj.name!r}): T_m2c is not finite")
            (fx, skew), fy = intrinsics[b, 0, :2], intrinsics[b, 1, 1]
            if not np.isfinite(intrinsics[b]).all() or min(fx, fy) <= 0 or abs(skew) > 1e-9 * fx:
                raise ValueError(f"sample {b}: K must be finite with fx, fy > 0 and no skew, "
                                 f"got {intrinsics[b].tolist()}")
        generator = generator if generator is not None else self._default_generator()
        flags = pyrender.RenderFlags.NONE
        if not self.cull_faces:
            flags |= pyrender.RenderFlags.SKIP_CULL_FACES

        rgb = np.zeros((B, H, W, 3), np.uint8)
        depth = np.zeros((B, H, W), np.float32)
        ctx = _context()
        with ctx.lock:
            ctx.offscreen.viewport_width, ctx.offscreen.viewport_height = W, H
            ctx.camera.znear, ctx.camera.zfar = self.znear, self.zfar
            for b, obj in enumerate(objects):
                ctx.scene.set_pose(ctx.show(obj), poses[b])
                ctx.camera.fx, ctx.camera.fy = intrinsics[b, 0, 0], intrinsics[b, 1, 1]
                ctx.camera.cx, ctx.camera.cy = intrinsics[b, 0, 2] + 0.5, intrinsics[b, 1, 2] + 0.5
                ctx.set_lights(self.lighting.sample(torch.from_numpy(poses[b, :3, 3]), generator))
                rgb[b], depth[b] = ctx.offscreen.render(ctx.scene, flags)
        # Converted in numpy: torch's thread pool costs more than these few pixels (CPU).
        rgb_f = np.ascontiguousarray(rgb.transpose(0, 3, 1, 2), dtype=np.float32)
        rgb_f /= np.float32(255.0)
        device = T_m2c.device
        return RenderOutput(rgb=torch.from_numpy(rgb_f).to(device), depth=torch.from_numpy(depth).to(device),
                            mask=torch.from_numpy(depth > 0).to(device))

    @staticmethod
    def device_name() -> str:
        """The OpenGL renderer of this process's context (e.g. "llvmpipe ..." for Mesa on CPU)."""
        ctx = _context()
        with ctx.lock:
            ctx.offscreen._platform.make_current()
            name = GL.glGetString(GL.GL_RENDERER)
            ctx.offscreen._platform.make_uncurrent()
        return name.decode() if isinstance(name, bytes) else str(name)

    @staticmethod
    def clear_cache() -> None:
        """Free this process's GL context and uploaded meshes (the next render starts afresh)."""
        global _CONTEXT
        if _CONTEXT is not None and _CONTEXT.pid == os.getpid():
            _CONTEXT.delete()
            _CONTEXT = None
