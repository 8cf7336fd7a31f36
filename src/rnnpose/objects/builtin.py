"""Built-in procedural objects: the default object set when no dataset is at hand.

Seven textured, LINEMOD-sized objects (diameters 13-27 cm) built from lathes, ellipsoids,
boxes, tubes and holed plates without booleans, in metres with the origin at the
bounding-box centre. `eggbox` has a 180-degree symmetry about z (its texture too) and
`can` a continuous one about z (bands only); the others are asymmetric.
Geometry is written in centimetres and scaled once at the end.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import trimesh

from rnnpose.objects import textures as tx
from rnnpose.objects.model import DEFAULT_NUM_POINTS, ObjectModel
from rnnpose.objects.registry import ObjectRegistry
from rnnpose.objects.shapes import assemble, box, ellipsoid, holed_plate, lathe, lathe_pieces, merge, solid_box, tube
from rnnpose.objects.symmetry import rotation_about_axis, symmetry_set

CM = 0.01


def _rot(axis: Iterable[float], deg: float) -> np.ndarray:
    return rotation_about_axis(np.deg2rad(deg), list(axis))[:3, :3]


def mug() -> trimesh.Trimesh:
    r_out, r_in, height = 4.2, 3.8, 9.5
    wall = tx.stretched(tx.mottled((236, 232, 220), (214, 208, 196), seed=11), 2 * np.pi * r_out / height)
    wall[int(0.08 * wall.shape[0]) : int(0.16 * wall.shape[0])] = (180, 40, 50)
    wall = tx.draw_text(wall, "RNNPose", (30, 40, 110), centre=(0.5, 0.45), height=0.22)
    wall = tx.draw_logo(wall, (0.3, 0.45), 0.14, (200, 60, 40), (250, 220, 80))
    outer = lathe([(4.0, 0.0), (r_out, 0.35), (r_out, height)], wall)
    glaze = tx.mottled((120, 70, 40), (95, 55, 30), seed=12)
    bottom = [(0.0, 0.0), (4.0, 0.0)]
    rim_and_inside = [(r_out, height), (r_in, height)], [(r_in, height), (r_in, 0.8), (0.0, 0.8)]
    inner = lathe_pieces([bottom, *rim_and_inside], glaze)
    # D-shaped handle whose straight ends run into the wall, so its end caps stay hidden
    arc = np.linspace(np.pi / 2, -np.pi / 2, 25)[1:-1]
    bend = np.stack([4.6 + 2.6 * np.cos(arc), np.zeros_like(arc), 5.0 + 2.6 * np.sin(arc)], -1)
    path = np.concatenate([[[4.0, 0.0, 7.6], [4.6, 0.0, 7.6]], bend, [[4.6, 0.0, 2.4], [4.0, 0.0, 2.4]]])
    handle = tube(path, 0.6, tx.stripes((180, 40, 50), (150, 30, 40), period=32, angle_deg=90))
    return assemble([outer, inner, handle]).apply_scale(CM)


def can() -> trimesh.Trimesh:
    silver, red, white, gold = (200, 200, 205), (190, 30, 35), (240, 240, 235), (210, 170, 60)
    label = [(0.05, silver), (0.12, gold), (0.45, red), (0.5, white), (0.53, gold), (0.58, white), (0.9, red)]
    wall = tx.bands([*label, (0.95, gold), (1.0, silver)])
    ribbed = [(4.5, 0.4), (4.5, 3.8), (4.62, 4.0), (4.5, 4.2), (4.5, 9.8), (4.62, 10.0), (4.5, 10.2), (4.5, 13.6)]
    rings = [(0.3, (170, 170, 175)), (0.35, (120, 120, 125)), (0.7, (190, 190, 195)), (0.75, (130, 130, 135))]
    ends = tx.bands([*rings, (1.0, silver)])
    bottom = [(0.0, 0.3), (3.6, 0.3), (3.9, 0.0), (4.3, 0.0), (4.5, 0.4)]
    lid = [(4.5, 13.6), (4.3, 14.0), (4.0, 14.0), (3.9, 13.7), (0.0, 13.7)]
    return assemble([lathe(ribbed, wall), lathe_pieces([bottom, lid], ends)]).apply_scale(CM)


def eggbox() -> trimesh.Trimesh:
    pulp, dark, green = (196, 186, 160), (160, 150, 125), (60, 90, 50)
    sides_x = tx.mottled(pulp, dark, seed=21)
    sides_y = tx.draw_text(tx.mottled(pulp, dark, seed=22), "EGGS", green, height=0.35)
    top = tx.rot180_symmetric(tx.draw_logo(tx.mottled(pulp, dark, seed=23), (0.25, 0.5), 0.2, green, (240, 230, 200)))
    base = [p.transformed(t=(0, 0, 1.75)) for p in box((15.0, 10.0, 3.5), (sides_x, sides_y, top))]
    lip = [p.transformed(t=(0, 0, 2.6)) for p in box((15.6, 10.6, 0.4), (sides_x, sides_x, top))]
    # u-period 1/4 and rings only: a half turn of a dome about its own axis keeps its texture
    ribs = tx.stripes((210, 200, 175), (185, 175, 150), period=64, duty=0.5)
    dome_tex = np.minimum(ribs, tx.bands([(0.6, (230, 222, 200)), (1.0, (200, 190, 165))]))
    profile = [(0.0, 1.7), (1.2, 1.45), (1.9, 0.8), (2.2, 0.0), (2.2, -0.1), (0.0, -0.1)]
    dome = lathe(profile, dome_tex, sections=48)
    domes = [dome.transformed(t=(x, y, 3.5)) for x in (-4.6, 0.0, 4.6) for y in (-2.4, 2.4)]  # a half-turn-symmetric grid
    return assemble([*base, *lip, merge(domes, dome_tex)]).apply_scale(CM)


def duck() -> trimesh.Trimesh:
    yellow, dark_yellow, orange = (245, 205, 40), (215, 165, 20), (240, 120, 20)
    patches = tx.noise(32, cells=4) > 0.75
    body_tex = tx.mix(tx.mottled(yellow, dark_yellow, seed=31), tx.solid((235, 235, 225)), patches)
    body = ellipsoid((4.5, 3.2, 2.9), body_tex)
    head_centre = np.array([3.5, 0.0, 3.4])
    head = ellipsoid((2.3, 2.2, 2.3), tx.mottled(yellow, dark_yellow, seed=33)).transformed(t=head_centre)
    beak_tex = tx.mottled(orange, (200, 90, 10), seed=34)
    beak = ellipsoid((1.5, 0.95, 0.45), beak_tex, nu=32, nv=16).transformed(_rot((0, 1, 0), 8), (5.7, 0.0, 3.0))
    eye_tex = tx.bands([(0.75, (20, 20, 25)), (1.0, (250, 250, 250))])
    eyes = []
    for side in (-1.0, 1.0):
        direction = np.array([0.62, side * 0.5, 0.6]) / np.linalg.norm([0.62, 0.5, 0.6])
        eyes.append(ellipsoid((0.35, 0.35, 0.35), eye_tex, nu=16, nv=8).transformed(t=head_centre + 2.15 * direction))
    feathers = tx.stripes(dark_yellow, (190, 140, 15), period=24, angle_deg=30, duty=0.3)
    wing = ellipsoid((2.8, 0.6, 1.5), feathers)
    wings = [wing.transformed(_rot((1, 0, 0), s * 12) @ _rot((0, 1, 0), -15), (-0.4, s * 2.8, 0.7)) for s in (-1.0, 1.0)]
    tail_tex = tx.mottled(yellow, dark_yellow, seed=35)
    tail = ellipsoid((1.6, 1.3, 0.7), tail_tex).transformed(_rot((0, 1, 0), -35), (-4.4, 0.0, 1.4))
    return assemble([body, head, beak, merge(eyes, eye_tex), merge(wings, feathers), tail]).apply_scale(CM)


def drill() -> trimesh.Trimesh:
    along_x = _rot((0, 1, 0), 90)  # lathes turn about z; the drill's axis is x
    yellow, ink = (250, 210, 30), (20, 20, 20)
    body_tex = tx.stretched(tx.mottled((20, 140, 130), (10, 105, 100), seed=41), 2 * np.pi * 3.4 / 14.0)
    body_tex = tx.draw_text(body_tex, "RNN-18V", yellow, centre=(0.6, 0.55), height=0.18, outline=ink, rotate90=True)
    body_tex[:, int(0.12 * body_tex.shape[1]) : int(0.16 * body_tex.shape[1])] = yellow
    housing = [(0.0, -8.0), (2.8, -8.0), (3.4, -6.0), (3.4, 2.0), (2.6, 5.0), (2.0, 6.0), (0.0, 6.0)]
    body = lathe(housing, body_tex).transformed(along_x @ _rot((0, 0, 1), 90))  # text on the side
    chuck_tex = tx.stripes((120, 120, 125), (70, 70, 75), period=16)
    chuck = lathe([(0.0, 6.0), (1.5, 6.0), (1.5, 9.0), (0.9, 10.2), (0.0, 10.2)], chuck_tex).transformed(along_x)
    bit_tex = tx.stripes((60, 60, 65), (150, 150, 155), period=20, angle_deg=60)
    bit = lathe([(0.0, 10.0), (0.35, 10.0), (0.35, 13.4), (0.0, 14.0)], bit_tex, sections=16).transformed(along_x)
    handle = solid_box((3.0, 3.4, 10.0), tx.grip((45, 45, 50), seed=42))
    handle = handle.transformed(_rot((0, 1, 0), 15), (-2.6, 0.0, -6.2))
    stripes = tx.hazard((40, 160, 60), (35, 35, 40), period=40)
    battery_tex = tx.draw_text(stripes, "18V", (250, 250, 250), height=0.4, outline=ink)
    battery = solid_box((9.0, 7.0, 3.2), battery_tex).transformed(t=(-3.6, 0.0, -12.4))
    trigger = solid_box((1.0, 1.2, 2.4), tx.solid((200, 40, 40))).transformed(_rot((0, 1, 0), 15), (-0.4, 0.0, -3.6))
    return assemble([body, chuck, bit, handle, battery, trigger]).apply_scale(CM)


def bracket() -> trimesh.Trimesh:
    paint = tx.mottled((235, 120, 30), (205, 95, 20), seed=51)
    paint = tx.draw_text(paint, "RNN-42", (40, 30, 20), centre=(0.22, 0.78), height=0.09)
    paint = tx.draw_logo(paint, (0.8, 0.15), 0.07, (40, 40, 40), (235, 120, 30))
    holes = [[True, False, True], [False, True, False]]
    horizontal = holed_plate(holes, cell=4.0, thickness=0.5, hole_radius=0.9, texture=paint)
    brushed = tx.stripes((150, 160, 175), (125, 135, 150), period=6)
    metal = tx.mix(brushed, tx.hazard(period=40), tx.noise(52, cells=3) > 0.8)
    vertical = holed_plate([[False, True, True]], cell=4.0, thickness=0.5, hole_radius=1.1, texture=metal)
    up = np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])  # local x -> world z, local z -> world -x
    return assemble([horizontal, vertical.transformed(up, (0.5, 0.0, 0.5))]).apply_scale(CM)


def puncher() -> trimesh.Trimesh:
    blue, rubber = (40, 70, 160), (45, 45, 50)
    base = solid_box((12.0, 6.6, 1.4), tx.ruler((190, 190, 195), (30, 30, 30))).transformed(t=(0.0, 0.0, 0.7))
    block_tex = tx.draw_text(tx.mottled(blue, (30, 50, 120), seed=61), "PUNCH", (250, 250, 250), height=0.22)
    block = solid_box((4.0, 6.6, 3.0), block_tex).transformed(t=(-4.0, 0.0, 2.9))
    lever_tex = tx.draw_logo(tx.checker(rubber, (60, 60, 66), squares=16), (0.5, 0.5), 0.3, (220, 50, 40), (250, 250, 250))
    lever = solid_box((11.0, 5.6, 0.9), lever_tex).transformed(_rot((0, 1, 0), -8), (0.2, 0.0, 5.2))  # back rests on the block
    grip_axis = np.stack([np.full(9, 5.6), np.linspace(-2.8, 2.8, 9), np.full(9, 5.95)], -1)
    grip = tube(grip_axis, 0.6, tx.grip(rubber, seed=62))
    chrome = tx.stripes((210, 210, 215), (160, 160, 170), period=12)
    pin = [(0.0, 1.4), (0.55, 1.4), (0.55, 5.2), (0.0, 5.2)]
    pins = [lathe(pin, chrome, sections=24).transformed(t=(2.2, y, 0.0)) for y in (-1.6, 1.6)]
    guide = solid_box((5.0, 0.6, 0.6), tx.solid((150, 150, 155))).transformed(t=(1.5, -3.6, 0.3))
    return assemble([base, block, lever, grip, merge(pins, chrome), guide]).apply_scale(CM)


@dataclass(frozen=True)
class BuiltinSpec:
    """A built-in object: its mesh builder and symmetries (model frame, metres)."""

    build: Callable[[], trimesh.Trimesh]
    discrete: tuple[np.ndarray, ...] = ()
    continuous_axes: tuple[tuple[float, float, float], ...] = ()

    @property
    def symmetric(self) -> bool:
        return bool(self.discrete or self.continuous_axes)

    def symmetries(self, max_sym_disc_step: float = 0.01) -> np.ndarray:
        continuous = [(axis, (0.0, 0.0, 0.0)) for axis in self.continuous_axes]  # axes through the origin
        return symmetry_set(self.discrete, continuous, max_sym_disc_step)


BUILTIN_OBJECTS: dict[str, BuiltinSpec] = {
    "mug": BuiltinSpec(mug),
    "drill": BuiltinSpec(drill),
    "bracket": BuiltinSpec(bracket),
    "duck": BuiltinSpec(duck),
    "puncher": BuiltinSpec(puncher),
    "eggbox": BuiltinSpec(eggbox, discrete=(rotation_about_axis(np.pi, (0.0, 0.0, 1.0)),)),
    "can": BuiltinSpec(can, continuous_axes=((0.0, 0.0, 1.0),)),
}


@lru_cache(maxsize=None)
def _cached_mesh(name: str) -> trimesh.Trimesh:
    return BUILTIN_OBJECTS[name].build()


def builtin_mesh(name: str) -> trimesh.Trimesh:
    """A fresh copy of the textured mesh of a built-in object (metres)."""
    if name not in BUILTIN_OBJECTS:
        raise KeyError(f"unknown built-in object {name!r}; known: {sorted(BUILTIN_OBJECTS)}")
    return _cached_mesh(name).copy()


def builtin_objects(
    num_points: int = DEFAULT_NUM_POINTS, names: Iterable[str] | None = None, max_sym_disc_step: float = 0.01
) -> ObjectRegistry:
    """The built-in objects (all, or `names` in that order) as a registry."""
    names = list(BUILTIN_OBJECTS) if names is None else list(names)
    objects = []
    for name in names:
        mesh = builtin_mesh(name)
        spec = BUILTIN_OBJECTS[name]
        objects.append(
            ObjectModel.from_mesh(
                name,
                mesh,
                num_points=num_points,
                symmetries=spec.symmetries(max_sym_disc_step),
                symmetric=spec.symmetric,
            )
        )
    return ObjectRegistry(objects)
