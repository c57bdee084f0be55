"""``VelcroPhysics``: the MuJoCo scene plus the strip integrator, behind named accessors."""

from __future__ import annotations

import os

import numpy as np
import mujoco
from dm_control.mujoco import engine

from velcro_rl.envs import model as model_lib
from velcro_rl.envs import mujoco_kernels as kernels
from velcro_rl.envs.geometry import Geometry
from velcro_rl.envs.pinch import Pinch
from velcro_rl.envs.spec import CAMERA
from velcro_rl.envs.strip import Strip

# MuJoCo's warnings for a blown-up state (it resets the state itself when they fire).
_BAD_STATE = tuple(int(w) for w in (mujoco.mjtWarning.mjWARN_BADQPOS, mujoco.mjtWarning.mjWARN_BADQVEL,
                                    mujoco.mjtWarning.mjWARN_BADQACC))


DIVERGED_PINCH_LOAD = 3.0
"""Pinch loads above this many times the pinch's limit at one check are flagged as divergence: the
load rises with the gripper's motion, so it crosses 1 (the pinch lets go) well before; measured,
such jumps came from the strip solver under pulls of several hundred newtons (docs/simulator.md)."""
RGBD_MAX_DEPTH = 4.0
"""Depth (m) at which the camera image's depth channel is clipped (the camera is 2 m from the scene)."""


def render_backend_error(what: str, err: Exception) -> RuntimeError:
    """The error to raise when rendering fails: most often no offscreen GL backend was chosen (a
    headless machine without ``MUJOCO_GL=egl``), which MuJoCo reports only as a missing context."""
    return RuntimeError(
        f"cannot render {what} ({type(err).__name__}: {err}). Rendering needs an offscreen GL backend: set "
        f"MUJOCO_GL=egl (MUJOCO_GL is {os.environ.get('MUJOCO_GL')!r}) before starting Python "
        "(scripts/run.sh sets it where an EGL library exists)")


class VelcroPhysics(engine.Physics):
    """MuJoCo physics of the velcro scene with the strip's own implicit integrator (``strip.py``).

    Create with :meth:`create`. One instance serves every geometry: :meth:`set_geometry` moves the
    strip, the surface, the handle and the gripper in place (no recompilation).

    Stepping: :meth:`begin_move` plans a quintic move of the gripper; each call of :meth:`step`
    then advances MuJoCo by ``nstep`` steps along that plan. Every ``strip_interval`` MuJoCo steps
    the strip is solved once and hooks past their strength break; every ``substeps`` MuJoCo steps a
    tactile sample is recorded and the pinch checked. Between strip steps the handle feels the
    strip's linearised wrench.

    The handle is welded to the palm at the pinch centre; :attr:`pinch` decides from the load that
    weld carries whether the pads still hold the tab (``pinch.py``). Once they do not, the weld is
    released and :meth:`holding` is False.
    """

    # ------------------------------------------------------------------ construction
    @classmethod
    def create(cls, geometry: Geometry = Geometry(), params: model_lib.ModelParams = model_lib.ModelParams(),
               substeps: int = 7, strip_interval: int = 7) -> "VelcroPhysics":
        """Builds the scene for ``geometry``.

        Args:
          geometry: the initial geometry (:meth:`set_geometry` changes it later).
          params: physical parameters.
          substeps: MuJoCo steps per tactile sample.
          strip_interval: MuJoCo steps per strip step (the handle coupling is linearised between).
        """
        root = model_lib.build_model(geometry, params)
        physics = cls.from_xml_string(root.to_xml_string(), assets=root.get_assets())
        physics._configure(params, substeps, strip_interval)
        physics.set_geometry(geometry)
        return physics

    def _configure(self, params: model_lib.ModelParams, substeps: int, strip_interval: int) -> None:
        for name, value in (("substeps", substeps), ("strip_interval", strip_interval)):
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        self.params = params
        self._raw_model, self._raw_data = self.model.ptr, self.data.ptr  # skip dm_control's wrappers in hot loops
        # set_geometry moves bodies and geoms after compilation, so undo the compiler's shortcuts
        # that assume the compiled poses: "simple" bodies, frames flagged as coinciding with their
        # parent's, and the static bounding-volume tree of the world body (midphase off).
        m = self._raw_model
        m.body_simple[:] = 0
        m.dof_simplenum[:] = 0
        m.body_sameframe[:] = 0
        m.geom_sameframe[:] = 0
        m.site_sameframe[:] = 0
        m.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_MIDPHASE
        self.substeps = substeps
        self.strip_interval = strip_interval
        self._servo_ids = np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, f"servo_{a}") for a in "xyz"])
        self._slide_qpos = np.array([m.jnt_qposadr[m.joint(f"gripper_slide_{a}").id] for a in "xyz"])
        self._hinge_qpos = np.array([m.jnt_qposadr[m.joint(f"gripper_hinge_{a}").id] for a in "xyz"])
        self._handle_body = m.body("handle").id
        self._handle_qpos = m.jnt_qposadr[m.joint("handle_free").id]
        self._handle_dof = m.jnt_dofadr[m.joint("handle_free").id]
        self._handle_sites = np.array([m.site(f"handle_site_{j}").id for j in range(params.rows)])
        self._gripper_body = m.body("gripper").id
        self._palm_body = m.body("palm").id
        self._grasp_site = m.site("grasp_site").id
        self._pinch_weld = m.equality("pinch").id
        self.pinch = Pinch(params.grip_force, params.pad_friction, params.pad_half_size)
        self._pinch_load = 0.0
        self.peak_pinch_load = 0.0
        self._table_geoms = {"box": m.geom("table_box").id, "cylinder": m.geom("table_cylinder").id}
        self.strip: Strip | None = None
        self._no_trajectory = np.zeros((0, 3))
        self._trajectory = self._no_trajectory
        self._step_in_move = 0
        self._steps_since_strip = 0
        self.tactile_samples: list[np.ndarray] = []
        self.hook_breaks: list[tuple[int, int]] = []
        """This move's hook releases: ``(step_in_move, count)`` for each strip step that broke hooks, the
        MuJoCo step (counted from the move's start) at the end of that strip step. Read by the microphone
        (``velcro_rl.envs.microphone``); reset like :attr:`tactile_samples`."""
        self.diverged = False
        self._hold_lost = False

    # ------------------------------------------------------------------ geometry and reset
    def set_geometry(self, geometry: Geometry) -> None:
        """Moves the scene to ``geometry`` in place and resets the state (all hooks attached)."""
        p = self.params
        m = self.model.ptr
        self.geometry = geometry
        anchors, normals, surface = model_lib.strip_layout(geometry, p)
        s, _ = p.node_grid()
        _, tangents, _ = geometry.surface_frame(s[:, None], np.zeros((1, p.rows)))
        self._column_tangents = tangents[:, 0]
        for geom_type, geom_id in self._table_geoms.items():
            pose = model_lib.surface_geom_pose(geometry, p, geom_type)
            active = pose is not None
            if active:
                pos, quat, half = pose
                m.geom_pos[geom_id], m.geom_quat[geom_id] = pos, quat
                size = np.array(half if geom_type == "box" else (half[0], half[1], 0.0))
                m.geom_size[geom_id] = size
                extent = size if geom_type == "box" else np.array([size[0], size[0], size[1]])
                m.geom_aabb[geom_id] = np.concatenate([np.zeros(3), extent])
                m.geom_rbound[geom_id] = float(np.linalg.norm(extent))
            m.geom_contype[geom_id] = model_lib._TABLE_BIT if active else 0
            m.geom_conaffinity[geom_id] = model_lib._FOOT_BIT if active else 0
            m.geom_rgba[geom_id, 3] = 1.0 if active else 0.0
        handle_pos, handle_quat = model_lib.handle_frame(geometry, p)
        m.qpos0[self._handle_qpos:self._handle_qpos + 3] = handle_pos
        m.qpos0[self._handle_qpos + 3:self._handle_qpos + 7] = handle_quat
        handle_rot = model_lib._quat_to_mat(handle_quat)
        attachment = model_lib.handle_attachment_points(geometry, p)
        m.site_pos[self._handle_sites] = (attachment - handle_pos) @ handle_rot
        grasp_pos, palm_quat = model_lib.grasp_point(geometry, p)
        m.body_pos[self._gripper_body] = grasp_pos
        m.body_quat[self._palm_body] = palm_quat
        m.body_pos[self._handle_body] = handle_pos
        m.body_quat[self._handle_body] = handle_quat
        foot = m.geom("handle_foot").id
        m.geom_pos[foot], m.geom_quat[foot] = model_lib.handle_foot_pose(geometry, p)
        mujoco.mj_setConst(m, self._raw_data)  # inertia-dependent constants for the new poses
        if self.strip is None:
            self.strip = Strip(anchors, normals, surface, attachment, p.strip_params())
        else:
            self.strip.set_rest(anchors, normals, surface, attachment)
        self.reset_state()

    def reset_state(self) -> None:
        """MuJoCo state to its reference pose, all hooks attached, no move planned."""
        mujoco.mj_resetData(self.model.ptr, self.data.ptr)
        self.strip.reset()
        self.data.ctrl[self._servo_ids] = self.data.qpos[self._slide_qpos]
        self._trajectory = np.zeros((0, 3))
        self._step_in_move = 0
        self.tactile_samples = []
        self.hook_breaks = []
        self.diverged = False
        self._hold_lost = False
        self._raw_data.eq_active[self._pinch_weld] = 1
        self._pinch_load = 0.0
        self.peak_pinch_load = 0.0
        self._hooks_broken_total = 0
        self.__dict__.pop("_coupling_origin", None)
        mujoco.mj_forward(self.model.ptr, self.data.ptr)
        self._refresh_strip(self.timestep() * self.strip_interval)

    def grasp(self, settle_time: float = 0.1) -> None:
        """Lets the held strip settle for ``settle_time`` with the gripper still (the episode starts
        with the tab in the pinch)."""
        dt = self.timestep()
        for k in range(int(round(settle_time / dt))):
            self._advance(1, hold_servos=True)
            if (k + 1) % self.strip_interval == 0:
                self._refresh_strip(dt * self.strip_interval)
        self._check_pinch()
        self.tactile_samples = []
        self.hook_breaks = []

    # ------------------------------------------------------------------ stepping
    def begin_move(self, displacement: np.ndarray, nsteps: int) -> None:
        """Plans a quintic move of the gripper by ``displacement`` (m, world) over ``nsteps`` steps,
        starting from the gripper's current position."""
        # Moves chain from the last commanded position, as a position-controlled arm's do; after
        # a reset, or if the gripper lags far behind (blocked), from where it actually is.
        actual = self._raw_data.qpos[self._slide_qpos].copy()
        if len(self._trajectory) and np.linalg.norm(self._trajectory[-1] - actual) < 0.02:
            start = self._trajectory[-1].copy()
        else:
            start = actual
        tau = np.arange(1, nsteps + 1) / nsteps
        shape = 10 * tau ** 3 - 15 * tau ** 4 + 6 * tau ** 5
        self._trajectory = start + shape[:, None] * np.asarray(displacement, float)[None, :]
        self._step_in_move = 0
        self.tactile_samples = []
        self.hook_breaks = []
        self._hooks_broken_total = 0

    def step(self, nstep: int = 1) -> None:
        """Advances ``nstep`` MuJoCo steps along the planned move (the strip every ``strip_interval``).

        Never raises on divergence: it sets :attr:`diverged` and stops, so the task can end the
        episode with a flag. It also stops once the pinch has let go of the tab.
        """
        remaining = nstep
        while remaining > 0:
            if self.diverged or self._hold_lost:
                return
            # Run MuJoCo up to the next event: a strip step or a tactile sample. Strip steps are
            # counted across moves, so they stay evenly spaced when a move's length is not a
            # multiple of the interval.
            steps = min(remaining, self.strip_interval - self._steps_since_strip,
                        self.substeps - self._step_in_move % self.substeps)
            self._advance(steps)
            remaining -= steps
            self._step_in_move += steps
            self._steps_since_strip += steps
            if self._steps_since_strip == self.strip_interval:
                self._refresh_strip(self._raw_model.opt.timestep * self.strip_interval)
            if self._step_in_move % self.substeps == 0:
                load = self.pinch_wrench()  # read once: the tactile sample and the pinch check share it
                self.tactile_samples.append(self.fingertip_wrenches(load).ravel())
                self._check_pinch(load)

    def _advance(self, steps: int, hold_servos: bool = False) -> None:
        """``steps`` MuJoCo steps along the planned move (servo targets unchanged with
        ``hold_servos``), with the strip's linearised pull on the handle (compiled loop)."""
        d = self._raw_data
        kernels.advance(self._raw_model._address, d._address, steps, self._step_in_move,
                        self._no_trajectory if hold_servos else self._trajectory, d.ctrl, self._servo_ids,
                        d.qpos, self._handle_qpos, self._coupling_origin, self._coupling_quat,
                        self._coupling_wrench, self._coupling_stiffness, d.xfrc_applied[self._handle_body])

    def _handle_motion(self) -> np.ndarray:
        """[6] rigid motion of the handle since the last strip step: translation, rotation vector."""
        motion = np.empty(6)
        kernels.handle_motion(self._raw_data.qpos, self._handle_qpos, self._coupling_origin, self._coupling_quat,
                              motion)
        return motion

    def _check_warnings(self) -> None:
        """Flags divergence if MuJoCo raised a bad-state warning (its counters are sticky, so this
        runs once per strip step rather than after every MuJoCo step)."""
        warnings = self._raw_data.warning
        if warnings[_BAD_STATE[0]].number or warnings[_BAD_STATE[1]].number or warnings[_BAD_STATE[2]].number:
            self.diverged = True

    def _refresh_strip(self, dt: float) -> None:
        """One strip step with the handle where it is now, hook breaks, coupling and drawing."""
        self._steps_since_strip = 0
        d = self._raw_data
        q = self._handle_qpos
        self._check_warnings()
        mujoco.mj_kinematics(self._raw_model, d)
        centre = d.qpos[q:q + 3].copy()
        if hasattr(self, "_coupling_origin"):
            self.strip.predict(self._handle_motion())
        broken = self.strip.break_hooks()
        self._hooks_broken_total += len(broken)
        if len(broken):
            self.hook_breaks.append((self._step_in_move, len(broken)))
        self.strip.step(d.site_xpos[self._handle_sites], centre, dt)
        if not (self.strip.finite and np.isfinite(d.qpos).all()) or np.abs(self.strip.positions).max() > 100.0:
            self.diverged = True
            self.strip.positions = np.nan_to_num(self.strip.positions, nan=0.0, posinf=0.0, neginf=0.0)
            self._coupling_stiffness = np.zeros((6, 6))
            self._coupling_wrench = np.zeros(6)
        else:
            self._coupling_stiffness = self.strip.handle_stiffness
            self._coupling_wrench = self.strip.handle_wrench
        self._set_coupling_damping()
        self._coupling_origin = centre
        self._coupling_quat = d.qpos[q + 3:q + 7].copy()

    def _set_coupling_damping(self) -> None:
        """Implicit part of the strip-handle coupling.

        Between strip steps the handle feels ``wrench - K @ motion`` explicitly. On its own that is
        unstable once ``K`` is stiff (many hooks loaded in shear) against the handle's mass at
        MuJoCo's timestep. Backward Euler on that spring adds a damping ``dt * K`` on the handle's
        velocity; MuJoCo integrates dof damping implicitly, so we set the handle's dof damping to a
        diagonal bound of ``dt * K`` (Gershgorin row sums, in the free joint's coordinates: world
        translation, body-frame rotation), which keeps the coupling stable at any stiffness.
        """
        q = self._handle_qpos
        kernels.coupling_damping(self._coupling_stiffness, self._raw_data.qpos[q + 3:q + 7], self._raw_model.opt.timestep,
                                 self._raw_model.dof_damping[self._handle_dof:self._handle_dof + 6])

    # ------------------------------------------------------------------ rendering
    def render(self, *args, scene_callback=None, uniform_strip: bool = False, **kwargs):
        """Renders like :meth:`dm_control.mujoco.Physics.render`, with the strip drawn in: attached
        nodes blue, peeled nodes orange, or with ``uniform_strip`` all one fabric colour (what a
        camera sees: a hook does not change colour when it lets go)."""

        def draw(physics, scene):
            physics._draw_strip(scene, uniform_strip)
            if scene_callback is not None:
                scene_callback(physics, scene)

        return super().render(*args, scene_callback=draw, **kwargs)

    def rgbd(self, size: int, camera: str = CAMERA) -> np.ndarray:
        """[4, size, size] float32 image of the fixed camera: RGB in [0, 1], then depth (m, clipped at
        ``RGBD_MAX_DEPTH``: the background). The strip is drawn in one colour and hides what lies
        behind it, so the peeling boundary is seen only where nothing (the flap, the gripper) stands
        in front of it. One render pass gives both (``render`` twice costs twice as much)."""
        cameras = self.__dict__.setdefault("_rgbd_cameras", {})
        key = (int(size), camera)
        if key not in cameras:
            try:
                cameras[key] = engine.Camera(self, height=int(size), width=int(size), camera_id=camera)
            except Exception as err:  # noqa: BLE001 - re-raised with the fix
                raise render_backend_error(f"the {camera!r} camera's RGB-D image", err) from err
            # Software rendering (egl on a CPU) spends most of a frame on the 4096^2 shadow map
            # and the reflections; the image does not need them.
            cameras[key].scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
            cameras[key].scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        cam = cameras[key]
        cam.update()
        self._draw_strip(cam.scene, uniform=True)
        rect = mujoco.MjrRect(0, 0, int(size), int(size))
        rgb = np.empty((int(size), int(size), 3), np.uint8)
        depth = np.empty((int(size), int(size)), np.float32)

        def draw_and_read():
            mujoco.mjr_render(rect, cam.scene.ptr, self.contexts.mujoco.ptr)
            mujoco.mjr_readPixels(rgb, depth, rect, self.contexts.mujoco.ptr)

        with self.contexts.gl.make_current() as ctx:
            ctx.call(draw_and_read)
        extent = self.model.stat.extent
        near, far = self.model.vis.map.znear * extent, self.model.vis.map.zfar * extent
        metres = near / (1.0 - depth * (1.0 - near / far))  # the depth buffer's [0, 1] to metres
        image = np.concatenate([np.moveaxis(rgb, -1, 0) / 255.0, np.minimum(metres, RGBD_MAX_DEPTH)[None]])
        return np.ascontiguousarray(image[:, ::-1]).astype(np.float32)  # the buffer's first row is the bottom

    def _draw_strip(self, scene: mujoco.MjvScene, uniform: bool = False) -> None:
        p = self.params
        half = np.array([0.45 * p.spacing, 0.45 * p.spacing, 0.0015])
        if uniform:
            fabric = np.array([0.8, 0.78, 0.7, 1.0], np.float32)
            colours = {True: fabric, False: fabric}
        else:
            colours = {True: np.array([0.15, 0.35, 0.8, 1.0], np.float32),
                       False: np.array([0.95, 0.55, 0.1, 1.0], np.float32)}
        normals = self.strip.normals
        for i, (position, attached) in enumerate(zip(self.strip.positions, self.strip.attached)):
            if scene.ngeom >= scene.maxgeom:
                return
            z = normals[i]
            x = np.cross([0.0, 1.0, 0.0], z) if abs(z[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
            x /= np.linalg.norm(x)
            mat = np.stack([x, np.cross(z, x), z], 1)
            # Grow first: dm_control's MjvScene.geoms only spans the ``ngeom`` geoms in use.
            scene.ngeom += 1
            mujoco.mjv_initGeom(scene.geoms[scene.ngeom - 1], mujoco.mjtGeom.mjGEOM_BOX, half, position,
                                mat.reshape(-1), colours[bool(attached)])

    # ------------------------------------------------------------------ accessors
    def hooks_attached(self) -> np.ndarray:
        """[num_hooks] bool: which hooks still hold (node order: column-major, ``column * rows + row``)."""
        return self.strip.attached.copy()

    def hooks_broken_in_move(self) -> int:
        """Hooks broken since the last :meth:`begin_move`."""
        return self._hooks_broken_total

    def peeled_fraction(self) -> float:
        return 1.0 - float(self.strip.attached.mean())

    def gripper_position(self) -> np.ndarray:
        """[3] world position of the gripper's grasp point."""
        return self.data.site_xpos[self._grasp_site].copy()

    def palm_heading(self) -> float:
        """Yaw (rad, about +z from +x) of the palm's x axis, which the grasp aligns with the strip's heading."""
        x_axis = self.data.xmat[self._palm_body].reshape(3, 3)[:, 0]
        return float(np.arctan2(x_axis[1], x_axis[0]))

    def gripper_pose(self) -> np.ndarray:
        """[6] gripper position (m) and orientation deviation (its three hinge angles, rad)."""
        return np.concatenate([self.gripper_position(), self.data.qpos[self._hinge_qpos]])

    def pinch_wrench(self) -> tuple[np.ndarray, np.ndarray]:
        """Force and torque (palm frame, torque about the pinch centre) that the handle passes to the
        palm through the pinch: the load the pads carry. Zeros once the hold is lost.

        Read from the weld's constraint force: MuJoCo's first three rows are the force on the palm
        in the world frame, the last three twice the torque in the palm's frame (the weld's
        rotational residual is half the rotation vector), about the weld's anchor, the pinch centre.
        """
        d = self._raw_data
        rows = np.flatnonzero((d.efc_type == int(mujoco.mjtConstraint.mjCNSTR_EQUALITY))
                              & (d.efc_id == self._pinch_weld))
        if rows.size != 6:
            return np.zeros(3), np.zeros(3)
        values = d.efc_force[rows]
        rotation = d.xmat[self._palm_body].reshape(3, 3)
        return rotation.T @ values[:3], 0.5 * values[3:]

    def fingertip_wrenches(self, load: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
        """[2, 6] force (N) and torque about the fingertip (N m) that the tab exerts on each pad
        (left, right), world frame: half the pinch's load each, plus the squeeze (``Pinch``).
        ``load``: :meth:`pinch_wrench` if already read."""
        if self._hold_lost:
            return np.zeros((2, 6))
        force, torque = self.pinch_wrench() if load is None else load
        local = self.pinch.finger_wrenches(force, torque)
        rotation = self._raw_data.xmat[self._palm_body].reshape(3, 3)
        return np.concatenate([local[:, :3] @ rotation.T, local[:, 3:] @ rotation.T], axis=1)

    def pinch_load(self) -> float:
        """The pinch's load at the last check against its limit (``Pinch.load``; above 1 it let go)."""
        return self._pinch_load

    def _check_pinch(self, load: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        """Releases the tab once the load leaves the pads' friction limit.

        A load of more than ``DIVERGED_PINCH_LOAD`` times the limit at one check (checks are 33 ms
        apart) is no peel but a failed solve: the episode is flagged as diverged, not as a lost hold.
        """
        if self._hold_lost:
            return
        self._pinch_load = self.pinch.load(*(self.pinch_wrench() if load is None else load))
        self.peak_pinch_load = max(self.peak_pinch_load, self._pinch_load)
        if self._pinch_load > DIVERGED_PINCH_LOAD:
            self.diverged = True
        if self._pinch_load > 1.0:
            self._hold_lost = True
            self._raw_data.eq_active[self._pinch_weld] = 0

    def holding(self) -> bool:
        """False once the pinch has let go of the tab (its load exceeded the pads' limit)."""
        return not self._hold_lost

    def peeling_boundary(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """True peeling boundary: centre point, outward surface normal, and the unit surface tangent
        pointing toward the part still attached. Defined on the first column with a hook attached;
        once all hooks are broken, the last column's values."""
        p = self.params
        attached = self.strip.attached.reshape(p.columns, p.rows)
        columns = np.flatnonzero(attached.any(1))
        column = int(columns[0]) if columns.size else p.columns - 1
        rows = attached[column] if columns.size else np.ones(p.rows, bool)
        anchors = self.strip.anchors.reshape(p.columns, p.rows, 3)[column, rows]
        normals = self.strip.normals.reshape(p.columns, p.rows, 3)[column, rows]
        normal = normals.mean(0)
        return anchors.mean(0), normal / np.linalg.norm(normal), self._column_tangents[column].copy()
