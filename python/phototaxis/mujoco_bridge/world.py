"""The robot and its arena in MuJoCo: placement, wheel velocity targets, the physics clock,
the three light sensors and the bumpers. The bridge's loop (`bridge.py`) drives it.

Light (docs/bridges.md, `[bridge.mujoco.light]`): each sensor reads the lamp's irradiance
at the sensor — inverse-square falloff, the cosine of the angle between the sensor's axis
and the lamp raised to `directivity`, nothing when a ray cast from the sensor to the bulb
(`mj_ray`) hits anything but the lamp first — compressed and scaled as
`ambient + gain * ln(1 + irradiance)`, with seeded noise, rounded and clamped to the range
the sensor service expects (0..100). Bumpers: a contact between a robot geom and a wall or
the lamp (`class="obstacle"`, listed from 1 cm off) is a front touch when it lies ahead of
the axle, else a rear one.

Units: the model is in metres; poses, speeds and distances outside it are in cm and degrees.
"""

import math

import mujoco
import numpy as np

FRAME_TOUCH_FRONT = 1 << 2
FRAME_TOUCH_REAR = 1 << 3
FRAME_OUT_OF_BOUNDS = 1 << 4
SENSORS = ("sensor_left", "sensor_forward", "sensor_right")
#: Where the robot's origin (the axle) rests: one wheel radius above the floor, plus a hair
#: so that a placed robot does not start inside the floor.
REST_Z_M = 0.0285
#: Only scene geoms (group 0) can hide the lamp: the robot's own (group 1) never do.
SCENE_GROUPS = np.array([1, 0, 0, 0, 0, 0], dtype=np.uint8)


class ModelError(Exception):
    """The model lacks something the bridge relies on."""


class World:
    """One MuJoCo model and its data, with the reference world's placement and lamp."""

    def __init__(self, model_path, settings, world, seed):
        try:
            self.model = mujoco.MjModel.from_xml_path(str(model_path))
        except Exception as e:  # MuJoCo raises ValueError with the parser's message
            raise ModelError(f"model {model_path}: {e}") from None
        self.model.opt.timestep = settings["physics_step_ms"] / 1000.0
        self.data = mujoco.MjData(self.model)
        self.light = settings["light"]
        self.settle_steps = round(settings["settle_ms"] / settings["physics_step_ms"])
        self.world = world
        self.motion_noise = world["motion"]["wheel_noise"]
        m = self.model

        def named(kind, name):
            i = mujoco.mj_name2id(m, kind, name)
            if i < 0:
                raise ModelError(f"model {model_path}: no {kind.name[5:].lower()} {name!r}")
            return i

        self.robot = named(mujoco.mjtObj.mjOBJ_BODY, "robot")
        lamp_body = named(mujoco.mjtObj.mjOBJ_BODY, "lamp")
        self.lamp_mocap = m.body_mocapid[lamp_body]
        if self.lamp_mocap < 0:
            raise ModelError(f"model {model_path}: body 'lamp' must be mocap=\"true\"")
        self.lamp_geom = named(mujoco.mjtObj.mjOBJ_GEOM, "lamp")
        self.bulb = named(mujoco.mjtObj.mjOBJ_SITE, "bulb")
        self.sensors = [named(mujoco.mjtObj.mjOBJ_SITE, s) for s in SENSORS]
        free = named(mujoco.mjtObj.mjOBJ_JOINT, "robot")
        self.qpos0 = m.jnt_qposadr[free]
        self.qvel0 = m.jnt_dofadr[free]
        self.wheel_qpos = [m.jnt_qposadr[named(mujoco.mjtObj.mjOBJ_JOINT, j)]
                           for j in ("left", "right")]
        self.actuators = [named(mujoco.mjtObj.mjOBJ_ACTUATOR, a) for a in ("left", "right")]
        wheel = named(mujoco.mjtObj.mjOBJ_GEOM, "wheel_left")
        self.wheel_radius_cm = float(m.geom_size[wheel][0]) * 100.0
        robot_bodies = {b for b in range(m.nbody) if self._descends(b, self.robot)}
        self.robot_geoms = {g for g in range(m.ngeom) if m.geom_bodyid[g] in robot_bodies}
        # MuJoCo keeps no class per geom: the listing margin `class="obstacle"` gives marks them.
        self.obstacles = {g for g in range(m.ngeom)
                          if m.geom_margin[g] > 0 and g not in self.robot_geoms}
        self.obstacles.add(self.lamp_geom)
        self.geomid = np.zeros(1, dtype=np.int32)
        self.ray = np.zeros(3)
        self.reseed(seed)
        self.set_lamp(world["lamp_position"])

    def _descends(self, body, ancestor):
        while body > 0:
            if body == ancestor:
                return True
            body = self.model.body_parentid[body]
        return False

    def reseed(self, seed):
        """A fresh noise source (and the physics at rest), for a run or a respawn."""
        self.rng = np.random.Generator(np.random.PCG64(seed))
        mujoco.mj_resetData(self.model, self.data)
        self.targets = np.zeros(2)

    def set_lamp(self, position_cm):
        self.data.mocap_pos[self.lamp_mocap][:2] = [position_cm[0] / 100.0,
                                                     position_cm[1] / 100.0]
        mujoco.mj_forward(self.model, self.data)

    def lamp(self):
        x, y = self.data.mocap_pos[self.lamp_mocap][:2]
        return [float(x) * 100.0, float(y) * 100.0]

    # --- placement and pose -------------------------------------------------------------

    def place_at_start(self):
        """The reference world's placement: the start pose with Gaussian noise."""
        x, y, h = self.world["start_pose"]
        xy = self.world["start_noise_xy_cm"]
        hd = self.world["start_noise_heading_deg"]
        self.set_pose(x + self.rng.normal(0, xy) if xy else x,
                      y + self.rng.normal(0, xy) if xy else y,
                      h + self.rng.normal(0, hd) if hd else h)

    def set_pose(self, x_cm, y_cm, heading_deg):
        """Puts the robot at rest at a pose and lets it settle onto its wheels and caster."""
        d = self.data
        half = math.radians(heading_deg) / 2
        d.qpos[self.qpos0:self.qpos0 + 7] = [x_cm / 100.0, y_cm / 100.0, REST_Z_M,
                                             math.cos(half), 0.0, 0.0, math.sin(half)]
        d.qvel[self.qvel0:self.qvel0 + 6] = 0.0
        for a in self.wheel_qpos:
            d.qpos[a] = 0.0
        d.qvel[:] = 0.0
        self.stop()
        mujoco.mj_forward(self.model, d)
        self.step(self.settle_steps)

    def pose(self):
        """x cm, y cm, heading degrees in (-180, 180]."""
        x, y, _, w, qx, qy, qz = self.data.qpos[self.qpos0:self.qpos0 + 7].tolist()
        heading = math.degrees(math.atan2(2 * (w * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz)))
        return [x * 100.0, y * 100.0, heading]

    # --- wheels and physics ---------------------------------------------------------------

    def drive(self, speeds_cm_s):
        """Wheel velocity targets (cm/s at the rim), each with its seeded slip noise."""
        for i, speed in enumerate(speeds_cm_s):
            noise = 1.0 + self.rng.normal(0, self.motion_noise) if self.motion_noise else 1.0
            self.targets[i] = speed * noise / self.wheel_radius_cm
        self.data.ctrl[self.actuators] = self.targets

    def stop(self):
        self.targets[:] = 0.0
        self.data.ctrl[self.actuators] = 0.0

    def step(self, n):
        if n > 0:
            mujoco.mj_step(self.model, self.data, nstep=int(n))

    def steps_for_ms(self, ms):
        return round(ms / 1000.0 / self.model.opt.timestep)

    def drive_for(self, speeds_cm_s, duration_ms):
        """Lockstep: the command's duration in physics, then the wheels stopped and the
        robot let settle before it is sensed."""
        self.drive(speeds_cm_s)
        self.step(self.steps_for_ms(duration_ms))
        self.stop()
        self.step(self.settle_steps)

    # --- sensing ------------------------------------------------------------------------

    def forward(self):
        """Positions from the current state: `mj_step` leaves them one step behind it."""
        mujoco.mj_forward(self.model, self.data)

    def readings(self):
        """Left, forward, right readings. On Python floats: for three 3-vectors NumPy's cost
        per call is more than the arithmetic, which is the same."""
        d, light = self.data, self.light
        bx, by, bz = d.site_xpos[self.bulb].tolist()
        positions, axes = d.site_xpos.tolist(), d.site_xmat.tolist()
        noise_sd = light["noise_sd"]
        noises = self.rng.normal(0, noise_sd, 3).tolist() if noise_sd else (0.0, 0.0, 0.0)
        out = []
        for site, noise in zip(self.sensors, noises):
            x, y, z = positions[site]
            dx, dy, dz = bx - x, by - y, bz - z
            dist_m = math.sqrt(dx * dx + dy * dy + dz * dz)
            ux, uy, uz = dx / dist_m, dy / dist_m, dz / dist_m
            axis = axes[site]  # the site's x axis: the first column of its frame
            cos = axis[0] * ux + axis[3] * uy + axis[6] * uz
            irradiance = 0.0
            if cos > 0 and self.visible(site, (ux, uy, uz), dist_m):
                d_cm = dist_m * 100.0
                irradiance = (light["power"] * cos ** light["directivity"]
                              / (d_cm * d_cm + light["softening_cm"] ** 2))
            mean = light["ambient"] + light["gain"] * math.log1p(irradiance)
            out.append(float(min(max(round(mean + noise), 0.0), light["max_reading"])))
        return out

    def visible(self, site, direction, dist_m):
        """Nothing of the scene but the lamp itself between the sensor and the bulb."""
        self.ray[:] = direction
        hit = mujoco.mj_ray(self.model, self.data, self.data.site_xpos[site], self.ray,
                            SCENE_GROUPS, 1, self.robot, self.geomid)
        return hit < 0 or hit >= dist_m or int(self.geomid[0]) == self.lamp_geom

    def contact_flags(self, pose=None):
        """FRAME_TOUCH_* from the contacts, FRAME_OUT_OF_BOUNDS behind the lamp, for the
        robot at `pose` (default `pose()`). The contacts are read as arrays: a Python object per
        contact costs more than the rest of a step's sensing."""
        d = self.data
        x, y, heading = self.pose() if pose is None else pose
        flags = 0
        if d.ncon:
            h = math.radians(heading)
            contacts = d.contact
            for i, (g1, g2) in enumerate(contacts.geom.tolist()):
                if not ((g1 in self.robot_geoms and g2 in self.obstacles)
                        or (g2 in self.robot_geoms and g1 in self.obstacles)):
                    continue
                cx, cy, _ = contacts.pos[i].tolist()
                px, py = cx * 100.0 - x, cy * 100.0 - y
                ahead = px * math.cos(h) + py * math.sin(h) >= 0
                flags |= FRAME_TOUCH_FRONT if ahead else FRAME_TOUCH_REAR
        if x > self.world["behind_lamp_x"]:
            flags |= FRAME_OUT_OF_BOUNDS
        return flags
