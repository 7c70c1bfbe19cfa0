"""Lidar FMU: the multi-sensor ToF rig and the arm-pose extraction (models.lidar).

Inputs phi1, phi2 are the true pose, used only to render the virtual scene; the
estimates come from the merged point cloud. Step it at 1 ms (or at most the
spacing of the sensors' triggers, 1/30 s / number of sensors): each sensor fires
at the first step at or after its trigger instant. Outputs change at 30 Hz and
hold in between; the frame estimate is published `processing_time` after the frame's
last shot. The predicted pose and the task phase are recomputed every step for the
step's end (models/lidar/observer.py).
"""
import math

from fmus.fmu_base import PortSlave, input_port, output, parameter
from models.lidar.observer import RigObserver
from models.lidar.pipeline import PROCESSING_TIME, LidarPipeline, ReplayedRig, SimulatedRig
from models.lidar.predictor import PosePredictor, PredictorSettings
from models.lidar.replay import ReplayReader, ReplayWriter
from models.lidar.rig import ArmGeometry, Rig, layout
from models.phase_estimator import PhaseEstimator, PhaseSettings, PhaseStatus

G = ArmGeometry


class Lidar(PortSlave):
    description = ("Multi-sensor LiDAR rig (8 or 4 RealSense L515-like ToF sensors, Open3D ray casting), "
                   "registration into the shoulder frame, arm pose from the merged point cloud; or a replay")
    ports = (
        parameter("layout", 8, "", "number of sensors: 8 (the planned rig) or 4 (the paper's current state)"),
        parameter("width", 160, "", "depth image width per sensor, pixels"),
        parameter("height", 120, "", "depth image height per sensor, pixels"),
        parameter("noise_sigma", 0.005, "m", "standard deviation of the range noise"),
        parameter("seed", 0, "", "seed of the range noise and dropouts"),
        parameter("dead_sensor", -1, "", "index of a failed sensor (-1: none)"),
        parameter("failed_sensors", 0, "", "bit mask of failed sensors (bit i: sensor i), besides dead_sensor; "
                  "may change during the run (an event), e.g. 255 all of the 8", tunable=True),
        parameter("processing_time", PROCESSING_TIME, "s", "time from a frame's last shot to the publication of "
                  "its estimate (the extraction's real-time budget)"),
        parameter("jerk_psd", PredictorSettings.jerk_psd, "rad2/s5",
                  "white-jerk spectral density of the predictor's constant-acceleration motion model"),
        parameter("task_period", PhaseSettings.period, "s", "nominal task period: the phase estimator's prior "
                  "(it measures the period itself)"),
        parameter("cobot_link", True, "", "the cobot's link bar is in the scene (and in the fit)"),
        parameter("a_contact", G.a_contact, "m", "distance shoulder to the link's pad on the upper arm"),
        parameter("payload_radius", 0.0, "m", "radius of a payload sphere at the hand (0: none)"),
        parameter("replay_dir", "", "", "recording to play back (empty: simulate the rig)"),
        parameter("record_dir", "", "", "write the simulated frames there, in the replay format (empty: no)"),
        input_port("phi1", 0.0, "rad", "true upper-arm angle (renders the virtual scene only)"),
        input_port("phi2", 0.0, "rad", "true forearm angle (renders the virtual scene only)"),
        output("phi1_est", "rad", "estimated upper-arm angle"),
        output("phi2_est", "rad", "estimated forearm angle"),
        output("x_elbow_est", "m", "estimated elbow position, x"),
        output("z_elbow_est", "m", "estimated elbow position, z"),
        output("x_hand_est", "m", "estimated hand position, x"),
        output("z_hand_est", "m", "estimated hand position, z"),
        output("valid", "", "the last frame gave a good fit (else the estimate is held)", start=False),
        output("n_points", "", "arm points used in the last fit", start=0),
        output("residual", "m", "RMS residual of the last fit"),
        output("latency", "s", "age of the estimate's data at its publication: publication time minus t_ref"),
        output("t_ref", "s", "time the estimate refers to (the frame's mean shot time)"),
        output("phi1_pred", "rad", "upper-arm angle predicted to now (Kalman filter over the frames)"),
        output("phi2_pred", "rad", "forearm angle predicted to now"),
        output("dphi1_pred", "rad/s", "upper-arm rate predicted to now"),
        output("dphi2_pred", "rad/s", "forearm rate predicted to now"),
        output("phi1_pred_std", "rad", "standard deviation of phi1_pred (the filter's covariance)", start=3.14159),
        output("phi2_pred_std", "rad", "standard deviation of phi2_pred", start=3.14159),
        output("x_hand_pred", "m", "hand position of the predicted pose, x"),
        output("z_hand_pred", "m", "hand position of the predicted pose, z"),
        output("pred_valid", "", "a valid frame within the predictor's horizon (else the prediction is held)",
               start=False),
        output("phase", "1", "task phase estimated from the predicted pose, fraction of the cycle in [0, 1) "
               "(as Task.phase; 0 before the first move is seen)"),
        output("phase_valid", "", "1 while phase_status is 1 (locked), else 0: for Controller.phase_valid",
               start=0),
        output("phase_status", "", "0 searching (no move seen yet), 1 locked, 2 lost (no valid pose for 0.3 s: "
               "the phase runs on at the estimated period)", start=0),
        output("period_est", "s", "task period estimated from the observed motion", start=6.0),
    )

    def setup(self):
        v, i = self.values, self.idx
        geo = ArmGeometry(a_contact=v[i.a_contact], r_payload=v[i.payload_radius],
                          r_link=G.r_link if v[i.cobot_link] else 0.0)
        self._dead: set[int] = set()
        if v[i.replay_dir]:
            source = ReplayedRig(ReplayReader(v[i.replay_dir]))
        else:
            sensors = layout(v[i.layout], v[i.width], v[i.height])
            if not -1 <= v[i.dead_sensor] < len(sensors):
                raise ValueError(f"dead_sensor = {v[i.dead_sensor]}: expected -1 (none) or a sensor index "
                                 f"0..{len(sensors) - 1}")
            self._dead = {v[i.dead_sensor]} if v[i.dead_sensor] >= 0 else set()
            rig = Rig(sensors, geo, None, v[i.noise_sigma], v[i.seed], ())
            record = ReplayWriter(v[i.record_dir], sensors) if v[i.record_dir] else None
            source = SimulatedRig(rig, record)
        for name in ("processing_time", "jerk_psd", "task_period"):
            if not (math.isfinite(v[getattr(i, name)]) and v[getattr(i, name)] >= 0):
                raise ValueError(f"{name} = {v[getattr(i, name)]}: expected a finite value >= 0")
        if not v[i.task_period] > 0:
            raise ValueError(f"task_period = {v[i.task_period]}: expected > 0 s")
        self.pipeline = LidarPipeline(source, {"geometry": geo}, v[i.processing_time])
        self.observer = RigObserver(self.pipeline, PosePredictor(PredictorSettings(jerk_psd=v[i.jerk_psd])),
                                    PhaseEstimator(PhaseSettings(period=v[i.task_period])), geo)
        self._apply_failures()
        self.geo = geo
        self._write = self.output_writer(("phi1_est", "phi2_est", "x_elbow_est", "z_elbow_est", "x_hand_est",
                                          "z_hand_est", "valid", "n_points", "residual", "latency", "t_ref"))
        self._write_now = self.output_writer(("phi1_pred", "phi2_pred", "dphi1_pred", "dphi2_pred", "phi1_pred_std",
                                              "phi2_pred_std", "x_hand_pred", "z_hand_pred", "pred_valid", "phase",
                                              "phase_valid", "phase_status", "period_est"))

    def _apply_failures(self):
        mask = self.value("failed_sensors")
        if not 0 <= mask < 1 << 30:
            raise ValueError(f"failed_sensors = {mask}: expected a bit mask >= 0")
        rig = getattr(self.pipeline.source, "rig", None)
        if rig is not None:   # a replay's sensors are what was recorded
            rig.dead = self._dead | {k for k in range(len(rig.sensors)) if mask >> k & 1}

    def on_tunable_change(self, names):
        self._apply_failures()

    def step(self, t, dt):
        v, i = self.values, self.idx
        r = self.observer.step(t, dt, v[i.phi1], v[i.phi2])
        e = r.estimate
        if r.published:
            self._write((e.phi1, e.phi2, *e.points(self.geo), e.valid, e.n_points, e.residual, r.latency, e.t_ref))
        self._write_now((*r.phi_pred, *r.dphi_pred, *r.std_pred, *r.hand_pred, r.pred_valid, r.phase,
                         int(r.phase_status == PhaseStatus.LOCKED), int(r.phase_status), r.period))

    def terminate(self):
        rec = getattr(self.pipeline.source, "record", None)
        if rec is not None:
            rec.close()
