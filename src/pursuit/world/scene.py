"""World layer, the scene: the iCub right eye, its babbling right arm and a moving textured plane, stepped
through the paper's curriculum (sessions of type 1 and 2, resets every 500 iterations).

One :class:`World` is one robot in one scene. It owns the renderer, the texture bank, the kinematics and the
named random streams of its trial. Per iteration it takes the eye acceleration indices, moves the eye (Eq. 1)
and the arm (babbling, or parked), and renders the 110x110 centre window of the right eye.

Ground truth that the learner never sees (``WorldStep.target_velocity_deg`` etc.) is computed from the
kinematics: the target eye velocity is the change, from t-1 to t, of the eye angles that would put the target
point on the optical axis. The target is the palm centre in type-2 sessions and in tests, and the plane's
centre (which follows a babbling hand's angular trajectory) in type-1 sessions.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np

from pursuit.config import Validated, param
from pursuit.rng import numpy_state, numpy_stream, set_numpy_state
from pursuit.senses.fovea import coarse_window, fine_window
from pursuit.senses.proprio import EncoderReadings, proprioception, push_readings, start_readings
from pursuit.world.eye import EyeConfig, EyeState, reset_eye, step_eye
from pursuit.world.kinematics import Kinematics
from pursuit.world.render import make_renderer
from pursuit.world.render.base import RenderConfig
from pursuit.world.robot import RobotConfig, build_robot_model
from pursuit.world.schedule import ArmRestConfig, ScheduleConfig, is_reset, is_session_start, session_type
from pursuit.world.texture_filter import prefilter_for_view
from pursuit.world.textures import TextureBank, TextureConfig
from pursuit.world.trajectory import BabbleConfig, Babbler

log = logging.getLogger(__name__)

FORWARD = np.array([-1.0, 0.0, 0.0])  # the iCub root frame is x backward, y right, z up: the robot looks along -x


@dataclass(frozen=True, kw_only=True)
class PlaneConfig(Validated):
    """The textured plane in front of the robot (paper, "Training and Testing Environment")."""

    distance_range_m: tuple[float, float] = param((0.4, 0.8), low=0.05, high=5.0, doc="distance ~ U(low, high) per texture")
    distance_m: float = param(0.0, low=0.0, high=5.0, doc="fixed distance; 0 draws from distance_range_m")
    subtend_deg: tuple[float, float] = param((136.0, 118.0), low=1.0, high=179.0, doc="angular size straight ahead")
    subtend_at_m: float = param(0.4, low=0.05, high=5.0, doc="distance at which subtend_deg holds (docs/model.md §11 #20)")

    @property
    def size_m(self) -> np.ndarray:
        """(2,) width, height in m: 1.98 x 1.33 m by default."""
        return 2 * self.subtend_at_m * np.tan(np.radians(np.asarray(self.subtend_deg)) / 2)


@dataclass(frozen=True, kw_only=True)
class WorldConfig(Validated):
    """Everything that defines the simulated world."""

    robot: RobotConfig = field(default_factory=RobotConfig)
    render: RenderConfig = field(default_factory=RenderConfig)
    eye: EyeConfig = field(default_factory=EyeConfig)
    babble: BabbleConfig = field(default_factory=BabbleConfig)
    plane: PlaneConfig = field(default_factory=PlaneConfig)
    textures: TextureConfig = field(default_factory=TextureConfig)
    schedule: ScheduleConfig = field(default_factory=ScheduleConfig)
    arm_rest: ArmRestConfig = field(default_factory=ArmRestConfig)


ON_HAND_RADIUS_M = 0.04  # the gaze counts as on the hand within this distance of the palm centre


@dataclass
class WorldStep:
    """What one iteration produces. Images and proprioception are the learner's input; the rest is ground truth.

    Attributes:
        fine: (55, 55) float32 fine fovea in [0, 1]; coarse: (55, 55) float32 coarse fovea.
        proprio: (16,) float32 raw encoder readings (see :mod:`pursuit.senses.proprio`).
        reset: True on the first iteration after a texture/eye reset (no learning across it).
        iteration: index of this iteration in the curriculum.
        session_type: 1 (arm parked, plane moves) or 2 (arm babbles, plane still).
        target_velocity_deg: (2,) [pan, tilt] deg/sample that would keep the target foveated.
        eye_velocity_deg: (2,) measured eye velocity (encoder difference), deg/sample.
        gaze_on_palm_m: (2,) where the optical axis meets the palm plane, in palm coordinates (m).
    """

    fine: np.ndarray
    coarse: np.ndarray
    proprio: np.ndarray
    reset: bool
    iteration: int
    session_type: int
    target_velocity_deg: np.ndarray
    eye_velocity_deg: np.ndarray
    gaze_on_palm_m: np.ndarray

    def gaze_to_palm_m(self) -> float:
        """Distance (m) from the palm centre to where the optical axis meets the palm plane; NaN when it misses the
        plane. The one test of "on the hand" for the slip below and the ``gaze_on_hand`` metric."""
        return float(np.linalg.norm(self.gaze_on_palm_m))

    def foveated_slip_deg(self, on_hand_radius_m: float = ON_HAND_RADIUS_M) -> np.ndarray:
        """(2,) slip of what the gaze falls on, deg/sample: the target's (v_target − v_eye) in type-1 sessions and
        while the gaze is within ``on_hand_radius_m`` of the palm centre, else the still plane's (−v_eye)."""
        if self.session_type == 2 and self.gaze_to_palm_m() > on_hand_radius_m:
            return -np.asarray(self.eye_velocity_deg, float)
        return np.asarray(self.target_velocity_deg, float) - np.asarray(self.eye_velocity_deg, float)


STREAMS = ("world.babble", "world.plane_path", "world.texture", "world.plane")


def _shared_kinematics(renderer, model) -> Kinematics:
    """The renderer's own kinematics when it has one for the same robot, else a new one: the renderer computes the
    eye's pose for the camera, and the gaze on the palm then reuses that pose from the cache instead of computing it
    again (one forward kinematics less per step, docs/speed.md "Stop 42")."""
    kin = getattr(renderer, "kin", None)
    same_robot = isinstance(kin, Kinematics) and kin.model.cfg == model.cfg
    return kin if same_robot else Kinematics(model)


class World:
    """One iCub scene stepped through the curriculum.

    Args:
        cfg: world settings.
        seed: root seed; the world draws from the named streams in :data:`STREAMS`.
        renderer: an existing renderer to reuse (tests); by default one is made from ``cfg.render``.
    """

    def __init__(self, cfg: WorldConfig, seed: int, renderer=None, textures: TextureBank | None = None) -> None:
        self.cfg = cfg
        self.model = build_robot_model(cfg.robot)
        self.renderer = renderer if renderer is not None else make_renderer(cfg.render, self.model)
        self.kin = _shared_kinematics(self.renderer, self.model)
        self.textures = textures if textures is not None else TextureBank(cfg.textures)
        self.renderer.set_plane(*self._plane_pose(np.zeros(3), 0.6))
        self.start(seed)

    # ----------------------------------------------------------------------------------------------- set-up
    def start(self, seed: int, iteration: int = 0) -> None:
        """(Re)start the curriculum at ``iteration`` with fresh random streams of ``seed``."""
        self.seed = seed
        self.rngs = {name: numpy_stream(seed, name) for name in STREAMS}
        self.arm_babbler = Babbler(self.cfg.babble, self.rngs["world.babble"])
        self.plane_babbler = Babbler(self.cfg.babble, self.rngs["world.plane_path"])
        self.iteration = iteration
        self.scripted_arm: np.ndarray | None = None
        self.scripted_wrist: np.ndarray | None = None  # (T,3) deg in appearance tests; None: the config's wrist
        self.wrist_deg: np.ndarray | None = None
        self.texture_index = -1
        self._begin_iteration(force_reset=True)

    def _plane_pose(self, direction: np.ndarray, distance: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Plane facing the robot whose centre lies along ``direction`` from the eye at depth ``distance``."""
        eye = self.kin.eye_centre  # not eye_pose(0): that would evict the eye's last pose from the cache
        d = direction if np.any(direction) else FORWARD
        center = eye + d * (distance / float(d @ FORWARD))
        return center, -FORWARD, self.cfg.plane.size_m

    def new_texture(self) -> None:
        """Draw the next plane texture and distance from the world's streams and put it on the plane, as every
        training reset does (``pursuit bench`` times it)."""
        cfg = self.cfg.plane
        low, high = cfg.distance_range_m
        self.distance = cfg.distance_m or float(self.rngs["world.plane"].uniform(low, high))
        self._show_texture(self.textures.sample(self.rngs["world.texture"]), self.distance)

    def _show_texture(self, index: int, distance_m: float) -> None:
        """Put texture ``index`` on the plane, low-passed for nearest-neighbour sampling at ``distance_m``."""
        key = (index, round(distance_m, 9))
        if key == getattr(self, "_shown_texture", None):
            return
        texture = self.textures.get(index)
        size = float(self.cfg.plane.size_m[0])
        self.renderer.set_texture(prefilter_for_view(texture, size, distance_m, self.cfg.render.focal_px)[0])
        self.texture_index, self._shown_texture = index, key

    # ------------------------------------------------------------------------------------------ kinematics
    def target_point(self) -> np.ndarray:
        """(3,) world position of what the eye should track now: palm centre, or the plane centre in type 1."""
        if self.session == 1 and self.scripted_arm is None:
            return self.plane_center
        return self.kin.palm_center(self.arm_deg[None], self.wrist_deg)[0]

    def _target_angles(self) -> np.ndarray:
        return self.kin.gaze_angles_to_point(self.target_point()[None])[0]

    def gaze_on_palm(self) -> np.ndarray:
        """(2,) m: the optical axis meets the palm plane here, in the palm frame's first two axes (Fig. 10)."""
        hand = self.kin.hand_pose(self.arm_deg[None], self.wrist_deg)[0]
        cam = self.kin.eye_pose(self.eye.position_deg)[0]
        palm = hand[:3, :3] @ self.kin.palm_point + hand[:3, 3]
        normal, origin, axis = hand[:3, 2], cam[:3, 3], cam[:3, 2]
        denom = float(axis @ normal)
        t = float((palm - origin) @ normal) / denom if abs(denom) > 1e-9 else math.inf
        hit = origin + axis * t if math.isfinite(t) and t > 0 else np.full(3, np.nan)
        return (hand[:3, :3].T @ (hit - palm))[:2]

    # ------------------------------------------------------------------------------------------- stepping
    def _begin_iteration(self, force_reset: bool = False) -> None:
        """Apply the curriculum at ``self.iteration``: session switches, texture and eye resets."""
        it, sched = self.iteration, self.cfg.schedule
        if self.scripted_arm is not None:  # a test trajectory: no curriculum, no resets
            self.session, self.reset_now = 2, force_reset
            self._move_arm_and_plane()
            return
        self.session = int(session_type(sched, it))
        self.reset_now = force_reset or bool(is_reset(sched, it))
        if force_reset or is_session_start(sched, it):
            self.arm_babbler.restart()
            self.plane_babbler.restart()
        if self.reset_now:
            self.new_texture()
            self.eye = reset_eye(self.cfg.eye, 1)
        self._move_arm_and_plane()
        if self.reset_now:
            self.readings = start_readings(self.arm_deg, self.eye.position_deg[0])
            self.prev_target = self._target_angles()

    def _move_arm_and_plane(self) -> None:
        if self.scripted_arm is not None:
            self.arm_deg = self.scripted_arm[min(self.iteration, len(self.scripted_arm) - 1)]
            if self.scripted_wrist is not None:
                self.wrist_deg = self.scripted_wrist[min(self.iteration, len(self.scripted_wrist) - 1)]
            return
        if self.session == 2:
            self.arm_deg = self.arm_babbler.next_sample()
        else:
            self.arm_deg = self.cfg.arm_rest.pose
            virtual_palm = self.kin.palm_center(self.plane_babbler.next_sample()[None], slot="virtual palm")[0]
            eye = self.kin.eye_centre  # not eye_pose(0): that would evict the real eye's last pose
            direction = (virtual_palm - eye) / np.linalg.norm(virtual_palm - eye)
            self.plane_center, normal, size = self._plane_pose(direction, self.distance)
            self.renderer.set_plane(self.plane_center, normal, size)
        if self.session == 2 and self.reset_now:  # a still plane, re-placed at each new texture's distance
            self.plane_center, normal, size = self._plane_pose(FORWARD, self.distance)
            self.renderer.set_plane(self.plane_center, normal, size)

    def observe(self) -> WorldStep:
        """Render and read the senses at the current iteration."""
        self.renderer.set_arm(self.arm_deg)
        if self.wrist_deg is not None:
            self.renderer.set_wrist(self.wrist_deg)
        self.renderer.set_eye(self.eye.position_deg[0])
        window = self.renderer.render_window()
        target = self._target_angles()
        readings = self.readings
        return WorldStep(
            fine=np.ascontiguousarray(fine_window(window)),
            coarse=coarse_window(window),
            proprio=proprioception(readings),
            reset=self.reset_now,
            iteration=self.iteration,
            session_type=self.session,
            target_velocity_deg=(target - self.prev_target).astype(np.float32),
            eye_velocity_deg=(readings.eye_deg[1] - readings.eye_deg[0]).astype(np.float32),
            gaze_on_palm_m=self.gaze_on_palm().astype(np.float32),
        )

    def step(self, action_index: np.ndarray) -> WorldStep:
        """Execute the eye acceleration indices (2,) [pan, tilt] and move to the next iteration."""
        self.prev_target = self._target_angles()
        self.eye = step_eye(self.cfg.eye, self.eye, np.asarray(action_index).reshape(1, 2))
        self.iteration += 1
        self._begin_iteration()
        if not self.reset_now:
            self.readings = push_readings(self.readings, self.arm_deg, self.eye.position_deg[0])
        return self.observe()

    # -------------------------------------------------------------------------------------------- testing
    def start_test(self, arm_trajectory: np.ndarray, texture_index: int, distance_m: float,
                   wrist_trajectory: np.ndarray | None = None) -> WorldStep:
        """Begin a fixed test trajectory: scripted arm (T,4) deg, given texture and plane distance, plane straight
        ahead, eye at zero velocity with its gaze through the palm centre (paper, "Training and Testing").
        ``wrist_trajectory`` (T,3) deg moves the wrist too (appearance tests); the learner is not told."""
        self.scripted_arm = np.asarray(arm_trajectory, dtype=float)
        if wrist_trajectory is not None:
            self.scripted_wrist = np.asarray(wrist_trajectory, dtype=float).reshape(-1, 3)
            self.wrist_deg = self.scripted_wrist[0]
        self.iteration = 0
        self.session = 2
        self.distance = distance_m
        self._show_texture(texture_index, distance_m)
        self.plane_center, normal, size_m = self._plane_pose(FORWARD, distance_m)
        self.renderer.set_plane(self.plane_center, normal, size_m)
        self.arm_deg = self.scripted_arm[0]
        gaze = self._target_angles()
        self.eye = EyeState(gaze[None].astype(float), np.zeros((1, 2)))
        self.reset_now = True
        self.readings = start_readings(self.arm_deg, gaze)
        self.prev_target = gaze
        return self.observe()

    def set_eye_velocity(self, velocity_deg: np.ndarray) -> None:
        """Impose the eye's velocity (2,) deg/sample; the next :meth:`step` with the zero acceleration moves by it
        (analyses that drive the eye themselves, e.g. Fig. 4C,D)."""
        self.eye = EyeState(self.eye.position_deg, np.asarray(velocity_deg, float).reshape(1, 2))

    def saccade_to_target(self) -> WorldStep:
        """Jump the gaze onto the target at zero velocity; the proprioceptive history restarts and the step is
        flagged as a reset (a saccade is no smooth self-motion)."""
        self.eye = EyeState(self._target_angles()[None].astype(float), np.zeros((1, 2)))
        self.readings = start_readings(self.arm_deg, self.eye.position_deg[0])
        self.prev_target = self._target_angles()
        self.reset_now = True
        return self.observe()

    def end_test(self) -> None:
        """Leave test mode; the curriculum continues at a reset."""
        self.scripted_arm = None
        if self.scripted_wrist is not None:
            self.scripted_wrist, self.wrist_deg = None, None
            self.renderer.set_wrist(np.asarray(self.cfg.robot.wrist_deg, float))

    # --------------------------------------------------------------------------------------- checkpoints
    def state(self) -> dict:
        """Everything needed to continue exactly (plain Python containers)."""
        return {
            "seed": self.seed,
            "iteration": self.iteration,
            "rngs": {k: numpy_state(g) for k, g in self.rngs.items()},
            "arm_babbler": self.arm_babbler.state(),
            "plane_babbler": self.plane_babbler.state(),
            "eye": self.eye.state(),
            "texture_index": self.texture_index,
            "distance": self.distance,
            "arm_deg": self.arm_deg.tolist(),
            "plane_center": np.asarray(getattr(self, "plane_center", np.zeros(3))).tolist(),
            "readings": {"arm": self.readings.arm_deg.tolist(), "eye": self.readings.eye_deg.tolist()},
            "prev_target": self.prev_target.tolist(),
            "session": self.session,
            "reset_now": self.reset_now,
        }

    def load_state(self, st: dict) -> None:
        """Continue from :meth:`state` output."""
        self.seed, self.iteration = st["seed"], st["iteration"]
        for k, g in self.rngs.items():
            set_numpy_state(g, st["rngs"][k])
        self.arm_babbler = Babbler.from_state(self.cfg.babble, st["arm_babbler"])
        self.plane_babbler = Babbler.from_state(self.cfg.babble, st["plane_babbler"])
        self.rngs["world.babble"], self.rngs["world.plane_path"] = self.arm_babbler.rng, self.plane_babbler.rng
        self.eye = EyeState.from_state(st["eye"])
        self.distance, self.arm_deg = st["distance"], np.asarray(st["arm_deg"], float)
        self.session, self.reset_now, self.scripted_arm = st["session"], st["reset_now"], None
        self.readings = EncoderReadings(np.asarray(st["readings"]["arm"]), np.asarray(st["readings"]["eye"]))
        self.prev_target = np.asarray(st["prev_target"], float)
        self._show_texture(st["texture_index"], self.distance)  # always: the filter depends on the distance too
        self.plane_center = np.asarray(st["plane_center"], float)
        self.renderer.set_plane(self.plane_center, -FORWARD, self.cfg.plane.size_m)

    def close(self) -> None:
        self.renderer.close()


def babbling_target_velocity_sd(cfg: WorldConfig, n_samples: int = 20_000, seed: int = 0) -> np.ndarray:
    """SD (2,) [pan, tilt] in deg/sample of the target eye velocity during babbling (kinematics only).

    The babbling speed (``babble.qd_max_deg_s``) is calibrated with this against the paper's eye-velocity SDs
    of 0.7337 (pan) and 0.6387 (tilt) deg/sample.
    """
    from pursuit.world.trajectory import babble_trajectory

    kin = Kinematics(build_robot_model(cfg.robot))
    arm = babble_trajectory(cfg.babble, numpy_stream(seed, "calibration.babble"), n_samples)
    angles = kin.gaze_angles_to_point(kin.palm_center(arm))
    return np.diff(angles, axis=0).std(axis=0)
