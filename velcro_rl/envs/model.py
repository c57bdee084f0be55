"""MJCF builder for the velcro peeling scene (one builder for every geometry variant).

The scene, built with dm_control's :mod:`~dm_control.mjcf`:

* the strip's layout: ``columns x rows`` nodes (default 36 x 6 at 2 cm) whose anchors sit
  ``node_height`` above the surface. The strip itself is integrated by ``velcro_rl.envs.strip``
  (see there why) and drawn by ``VelcroPhysics.render``; it is not a set of MuJoCo bodies.
* the handle: a free body with six attachment sites for the strip's first column and an upright tab.
* a floating parallel-jaw gripper: 3 slide + 3 hinge joints on position servos and two fingers
  whose pads pinch the tab. The pinch is a weld between palm and handle that carries whatever load
  the handle passes to it while that load stays inside the pads' friction limit (``pinch.py``);
  the pads themselves do not collide.
* the surface: a box (flat, cuboid edge) and a cylinder geom; the one not in use is switched off.

The geometry enters only through poses, so :func:`build_model` for one geometry compiles a model
that :meth:`VelcroPhysics.set_geometry` can move to any other geometry in place.
"""

from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np
from dm_control import mjcf

from velcro_rl.envs.geometry import Geometry
from velcro_rl.envs.strip import StripParams

# Collision bitmasks: only the handle's foot touches the table.
_FOOT_BIT = 1
_TABLE_BIT = 2


@dataclasses.dataclass(frozen=True)
class ModelParams:
    """Physical parameters of the scene (SI units). Defaults are documented in docs/simulator.md.

    Raises:
      ValueError: naming the field, for a non-positive size, mass, stiffness or an unstable
        stiffness/damping pair.
    """

    columns: int = 36
    rows: int = 6
    spacing: float = 0.02
    node_height: float = 0.003
    strip_mass: float = 0.04
    hook_stiffness: float = 400.0
    """N/m of a node's hooks against a pull off the surface (docs/simulator.md, "Constants")."""
    hook_shear_stiffness: float | None = 4000.0
    """N/m of a node's hooks against a displacement in the surface plane; None: ``hook_stiffness``."""
    hook_break_length: float = 0.02
    """m of normal displacement at which a node's hooks have all let go."""
    hook_shear_break_length: float = 0.01
    """m of in-plane displacement at which a node's hooks have all let go."""
    hook_damage_onset: float = 0.5
    """Share of the break displacement where a node's hooks start to let go (``Strip.break_hooks``):
    the node's strength is ``onset * stiffness * break_length``, 4 N off the surface, 20 N in shear."""
    hook_fold_opening: bool = True
    """A flap folded back over the attached part opens the front's hooks in peel instead of shearing
    them (``StripParams.fold_opening``; docs/simulator.md, "the fold"). False: the bare membrane."""
    link_stiffness: float = 1.2e5
    """N/m of each 2 cm in-plane link: 6 rows give the strip EA = 14.4 kN, a near-inextensible fabric."""
    surface_stiffness: float = 2.0e4
    strip_drag: float = 0.01
    strip_chord_confirm: bool = False
    """A chord step, not a full solve, confirms that a strip step has settled (``StripParams.chord_confirm``;
    off by default until the simulator's figures are rerun with it)."""
    handle_mass: float = 0.1
    tab_half_size: tuple[float, float, float] = (0.02, 0.003, 0.025)
    gripper_mass: float = 1.0
    gripper_kp: float = 2.0e4
    gripper_kv: float = 300.0
    gripper_force_limit: float = 300.0
    gripper_rot_kp: float = 50.0
    gripper_rot_kv: float = 2.0
    finger_mass: float = 0.2
    contact_solref: tuple[float, float] = (0.01, 1.0)
    contact_solimp: tuple[float, float, float] = (0.99, 0.999, 0.001)
    grip_force: float = 65.0
    """N per finger (the squeeze). With friction 1.2 the pinch holds 2 x 1.2 x 65 = 156 N along the pads:
    well above a peel inside the cone, below what a straight lift or a pull outside the cone needs
    (docs/simulator.md)."""
    pad_friction: float = 1.2
    pad_half_size: tuple[float, float] = (0.02, 0.02)
    """Half extent (m) of each pad's contact patch along the strip (x) and up (z)."""
    noslip_iterations: int = 0
    pinch_height: float = 0.027
    """Height (m) of the pinch centre above the strip's origin; the strip's end is attached there."""
    timestep: float = 0.5 / 105

    def __post_init__(self):
        if not isinstance(self.noslip_iterations, int) or self.noslip_iterations < 0:
            raise ValueError(f"ModelParams.noslip_iterations must be an integer >= 0, got {self.noslip_iterations!r}")
        for name in ("columns", "rows"):
            if not isinstance(getattr(self, name), int) or getattr(self, name) < 2:
                raise ValueError(f"ModelParams.{name} must be an integer >= 2, got {getattr(self, name)!r}")
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            if isinstance(value, float) and not (math.isfinite(value) and value > 0):
                raise ValueError(f"ModelParams.{field.name} must be a positive finite number, got {value!r}")
        shear = self.hook_shear_stiffness
        if shear is not None and not (isinstance(shear, (int, float)) and math.isfinite(shear) and shear > 0):
            raise ValueError(f"ModelParams.hook_shear_stiffness must be None or a positive finite number, got {shear!r}")
        if self.hook_damage_onset > 1.0:
            raise ValueError(f"ModelParams.hook_damage_onset must lie in (0, 1], got {self.hook_damage_onset!r}")
        if self.hook_break_length <= self.node_height:
            raise ValueError("ModelParams.hook_break_length must exceed node_height (pushes must not break hooks)")
        if self.timestep > 0.02:
            raise ValueError(f"ModelParams.timestep must be at most 0.02 s (contacts, servos), got {self.timestep}")

    def strip_params(self) -> StripParams:
        """The strip integrator's parameters."""
        return StripParams(link_stiffness=self.link_stiffness, hook_stiffness=self.hook_stiffness,
                           hook_shear_stiffness=self.hook_shear_stiffness, hook_break_length=self.hook_break_length,
                           hook_shear_break_length=self.hook_shear_break_length,
                           hook_damage_onset=self.hook_damage_onset, fold_opening=self.hook_fold_opening,
                           surface_stiffness=self.surface_stiffness,
                           node_mass=self.strip_mass / self.num_hooks, drag=self.strip_drag,
                           chord_confirm=self.strip_chord_confirm)

    @property
    def num_hooks(self) -> int:
        return self.columns * self.rows

    @property
    def strip_length(self) -> float:
        return self.columns * self.spacing

    def node_grid(self) -> tuple[np.ndarray, np.ndarray]:
        """Arc lengths ``s`` [columns] and lateral offsets ``y`` [rows] of the nodes (strip frame)."""
        s = self.spacing * (1 + np.arange(self.columns))
        y = self.spacing * (np.arange(self.rows) - (self.rows - 1) / 2)
        return s, y


def frame_quat(x_axis: np.ndarray, z_axis: np.ndarray) -> np.ndarray:
    """MuJoCo quaternion (w, x, y, z) of the frame with the given x and z axes (y = z cross x)."""
    y_axis = np.cross(z_axis, x_axis)
    mat = np.stack([x_axis, y_axis, z_axis], axis=1)
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, mat.reshape(-1))
    return quat


def handle_frame(geometry: Geometry, params: ModelParams) -> tuple[np.ndarray, np.ndarray]:
    """Position and upright orientation of the handle: z up, x along the strip's horizontal heading."""
    point, tangent, _ = geometry.surface_frame(np.zeros(1), np.zeros(1), params.node_height)
    heading = tangent[0] - tangent[0][2] * np.array([0.0, 0.0, 1.0])
    heading /= np.linalg.norm(heading)
    return point[0], frame_quat(heading, np.array([0.0, 0.0, 1.0]))


def build_model(geometry: Geometry = Geometry(), params: ModelParams = ModelParams()) -> mjcf.RootElement:
    """Builds the MJCF scene for ``geometry``.

    Node bodies, tendons, the handle and the gripper are laid out for ``geometry``; the structure
    (names, counts, order) does not depend on it, which is what lets one compiled model serve all
    geometries.
    """
    root = mjcf.RootElement(model="velcro")
    root.compiler.angle = "radian"
    root.option.timestep = params.timestep
    root.option.integrator = "implicitfast"
    root.option.cone = "elliptic"
    root.option.solver = "Newton"
    root.option.iterations = 20
    root.option.ls_iterations = 10
    # Soft contacts let a loaded grasp creep (4 cm over 15 s at 45 N measured without it); the
    # no-slip pass removes that, so the hold is lost only when friction really gives way.
    root.option.noslip_iterations = params.noslip_iterations
    root.option.jacobian = "sparse"
    root.size.memory = "64M"
    root.visual.headlight.ambient = (0.4, 0.4, 0.4)
    root.visual.map.znear = 0.01
    root.asset.add("texture", name="grid", type="2d", builtin="checker", rgb1=(0.35, 0.38, 0.42),
                   rgb2=(0.3, 0.33, 0.37), width=256, height=256)
    root.asset.add("material", name="table", texture="grid", texrepeat=(8, 8))
    root.worldbody.add("light", pos=(0, 0, 3), dir=(0, 0, -1), directional=True)
    # The strip starts at the origin (+-0.2 m) and runs 0.7 m in any yaw: "overview" looks at the origin
    # from 2 m (45-degree field of view: about +-0.85 m across), so every test geometry is in frame.
    root.worldbody.add("camera", name="overview", pos=(0.0, -1.3, 1.5), xyaxes=(1, 0, 0, 0, 0.756, 0.655))

    # Surfaces: both exist; VelcroPhysics.set_geometry poses one and switches the other off.
    for name, geom_type in (("table_box", "box"), ("table_cylinder", "cylinder")):
        pose = surface_geom_pose(geometry, params, geom_type)
        active = pose is not None
        pos, quat, size = pose if active else ((0, 0, -10), (1, 0, 0, 0), (0.1, 0.1, 0.1))
        # Both surfaces are compiled as colliding; VelcroPhysics.set_geometry switches off the unused one.
        root.worldbody.add("geom", name=name, type=geom_type, pos=pos, quat=quat, size=size[: 3 if geom_type == "box" else 2],
                           contype=_TABLE_BIT, conaffinity=_FOOT_BIT,
                           friction=(0.5, 0.005, 0.0001), material="table", rgba=(1, 1, 1, 1 if active else 0))

    _add_handle(root, geometry, params)
    _add_gripper(root, geometry, params)
    return root


def surface_geom_pose(geometry: Geometry, params: ModelParams, geom_type: str):
    """``(pos, quat, size)`` of the surface geom of ``geom_type`` for ``geometry``, or None if unused.

    The box's top face is the plane z = 0 of the strip frame (for a cuboid, its side face is x = edge);
    the cylinder's axis runs along the strip's width through (0, 0, -radius).
    """
    rot = geometry.rotation
    offset = np.asarray(geometry.offset)
    margin = 0.15  # how far the surface extends beyond the strip
    half_width = params.spacing * params.rows / 2 + margin
    if geom_type == "box" and geometry.kind == "flat":
        half = np.array([params.strip_length / 2 + margin, half_width, 0.05])
        centre = np.array([params.strip_length / 2, 0.0, -half[2]])
        local_rot = np.eye(3)
    elif geom_type == "box" and geometry.kind == "cuboid":
        depth = params.strip_length
        half = np.array([(geometry.edge + margin) / 2, half_width, depth / 2])
        centre = np.array([geometry.edge - half[0], 0.0, -half[2]])
        local_rot = np.eye(3)
    elif geom_type == "cylinder" and geometry.kind == "cylinder":
        half = np.array([geometry.radius, half_width, 0.0])
        centre = np.array([0.0, 0.0, -geometry.radius])
        local_rot = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])  # geom z axis along strip y
    else:
        return None
    world_rot = rot @ local_rot
    quat = frame_quat(world_rot[:, 0], world_rot[:, 2])
    return offset + rot @ centre, quat, tuple(half)


def strip_layout(geometry: Geometry, params: ModelParams):
    """Rest layout of the strip for ``geometry``: ``(anchors, normals, surface_points)``, each
    [columns, rows, 3] in the world frame (anchors are ``node_height`` above the surface)."""
    s, y = params.node_grid()
    surface, _, normals = geometry.surface_frame(s[:, None], y[None, :])
    return surface + params.node_height * normals, normals, surface


def handle_attachment_points(geometry: Geometry, params: ModelParams) -> np.ndarray:
    """[rows, 3] rest positions of the handle's attachment points: above the strip's origin line at
    the height of the pinch, where the fabric end of the strip runs up into the fingers."""
    _, y = params.node_grid()
    points, _, _ = geometry.surface_frame(np.zeros(params.rows), y, params.node_height)
    return points + np.array([0.0, 0.0, params.pinch_height])


def _add_handle(root: mjcf.RootElement, geometry: Geometry, params: ModelParams) -> None:
    position, quat = handle_frame(geometry, params)
    _, y = params.node_grid()
    tx, ty, tz = params.tab_half_size
    handle = root.worldbody.add("body", name="handle", pos=position, quat=quat)
    handle.add("freejoint", name="handle_free")
    handle.add("inertial", pos=(0, 0, 0), mass=params.handle_mass, diaginertia=(2e-5, 2e-5, 2e-5))
    # The tab and flange are drawn only: the pinch is a weld with a friction limit (pinch.py).
    handle.add("geom", name="tab", type="box", size=(tx, ty, tz), pos=(0, 0, 0.006 + tz), mass=0,
               contype=0, conaffinity=0, rgba=(0.9, 0.6, 0.1, 1))
    handle.add("geom", name="flange", type="box", size=(tx + 0.005, ty + 0.012, 0.002), pos=(0, 0, 0.002),
               mass=0, contype=0, conaffinity=0, rgba=(0.9, 0.6, 0.1, 1))
    # The foot is a disc lying on the surface (whatever the tilt), so the handle stands on it.
    foot_pos, foot_quat = handle_foot_pose(geometry, params)
    handle.add("geom", name="handle_foot", type="cylinder", size=(0.015, 0.001), pos=foot_pos, quat=foot_quat,
               mass=0, contype=_FOOT_BIT, conaffinity=_TABLE_BIT, rgba=(0.9, 0.6, 0.1, 1))
    handle.add("geom", name="handle_plate", type="box", size=(0.008, params.spacing * params.rows / 2, 0.002),
               contype=0, conaffinity=0, mass=0, rgba=(0.9, 0.6, 0.1, 1), group=1)
    rot = _quat_to_mat(quat)
    for j, point in enumerate(handle_attachment_points(geometry, params)):
        handle.add("site", name=f"handle_site_{j}", pos=rot.T @ (point - position), size=(0.002,))


def handle_foot_pose(geometry: Geometry, params: ModelParams) -> tuple[np.ndarray, np.ndarray]:
    """Pose of the handle's foot disc in the handle frame: parallel to the surface, just above it."""
    _, handle_quat = handle_frame(geometry, params)
    _, tangent, normal = geometry.surface_frame(np.zeros(1), np.zeros(1))
    rot = _quat_to_mat(handle_quat)
    local_normal = rot.T @ normal[0]
    local_tangent = rot.T @ tangent[0]
    return -(params.node_height - 0.0015) * local_normal, frame_quat(local_tangent, local_normal)


def grasp_point(geometry: Geometry, params: ModelParams) -> tuple[np.ndarray, np.ndarray]:
    """World position where the gripper holds the tab, and the palm's orientation."""
    position, quat = handle_frame(geometry, params)
    return position + np.array([0.0, 0.0, params.pinch_height]), quat


def _add_gripper(root: mjcf.RootElement, geometry: Geometry, params: ModelParams) -> None:
    position, quat = grasp_point(geometry, params)
    gripper = root.worldbody.add("body", name="gripper", pos=position, gravcomp=1)
    gripper.add("inertial", pos=(0, 0, 0), mass=params.gripper_mass, diaginertia=(0.005, 0.005, 0.005))
    for axis_name, axis in (("x", (1, 0, 0)), ("y", (0, 1, 0)), ("z", (0, 0, 1))):
        gripper.add("joint", name=f"gripper_slide_{axis_name}", type="slide", axis=axis)
    for axis_name, axis in (("x", (1, 0, 0)), ("y", (0, 1, 0)), ("z", (0, 0, 1))):
        gripper.add("joint", name=f"gripper_hinge_{axis_name}", type="hinge", axis=axis)
    palm = gripper.add("body", name="palm", quat=quat, gravcomp=1)
    palm.add("geom", name="palm", type="box", size=(0.02, 0.03, 0.01), pos=(0, 0, 0.04), contype=0,
             conaffinity=0, mass=0, rgba=(0.3, 0.3, 0.3, 1))
    palm.add("site", name="grasp_site", size=(0.003,))
    pad = (params.pad_half_size[0], 0.004, params.pad_half_size[1])
    gap = params.tab_half_size[1] + pad[1]
    for side, sign in (("left", 1.0), ("right", -1.0)):
        # The fingers stand closed on the tab; their pads are drawn, the pinch is the weld below.
        finger = palm.add("body", name=f"finger_{side}", pos=(0, sign * gap, 0), gravcomp=1)
        finger.add("inertial", pos=(0, 0, 0), mass=params.finger_mass, diaginertia=(1e-5, 1e-5, 1e-5))
        finger.add("geom", name=f"pad_{side}", type="box", size=pad, contype=0, conaffinity=0, mass=0,
                   rgba=(0.2, 0.2, 0.2, 1))
        finger.add("site", name=f"fingertip_{side}", pos=(0, 0, 0), size=(0.003,))
        finger.add("geom", name=f"finger_{side}_link", type="box", size=(0.004, 0.004, 0.02),
                   pos=(0, sign * 0.004, 0.03), contype=0, conaffinity=0, mass=0, rgba=(0.3, 0.3, 0.3, 1))
    # The pinch: the handle welded to the palm at the pinch centre (anchor in the handle's frame);
    # VelcroPhysics releases it once the load leaves the pads' friction limit (pinch.py).
    root.equality.add("weld", name="pinch", body1="palm", body2="handle", anchor=(0, 0, params.pinch_height),
                      relpose=(0, 0, 0, 1, 0, 0, 0), solref=params.contact_solref,
                      solimp=params.contact_solimp)
    for axis_name in ("x", "y", "z"):
        root.actuator.add("position", name=f"servo_{axis_name}", joint=f"gripper_slide_{axis_name}",
                          kp=params.gripper_kp, kv=params.gripper_kv, forcelimited=True,
                          forcerange=(-params.gripper_force_limit, params.gripper_force_limit),
                          ctrllimited=False)
    for axis_name in ("x", "y", "z"):
        root.actuator.add("position", name=f"servo_r{axis_name}", joint=f"gripper_hinge_{axis_name}",
                          kp=params.gripper_rot_kp, kv=params.gripper_rot_kv, ctrllimited=False)


def _quat_to_mat(quat: np.ndarray) -> np.ndarray:
    mat = np.empty(9)
    mujoco.mju_quat2Mat(mat, np.asarray(quat, float))
    return mat.reshape(3, 3)
