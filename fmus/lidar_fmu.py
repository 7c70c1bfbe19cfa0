"""Lidar FMU: the multi-sensor ToF rig and the arm-pose extraction (models.lidar).

Inputs phi1, phi2 are the true pose, used only to render the virtual scene; the
estimates come from the merged point cloud. Step it at 1 ms (or at most the
spacing of the sensors' triggers, 1/30 s / number of sensors): each sensor fires
at the first step at or after its trigger instant. Outputs change at 30 Hz and
hold in between.
"""

from fmus.fmu_base import PortSlave, input_port, output, parameter
from models.lidar.pipeline import LidarPipeline, ReplayedRig, SimulatedRig
from models.lidar.replay import ReplayReader, ReplayWriter
from models.lidar.rig import ArmGeometry, Rig, layout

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
        output("latency", "s", "publication time minus the time the estimate refers to"),
        output("t_ref", "s", "time the estimate refers to (the frame's mean shot time)"),
    )

    def setup(self):
        v, i = self.values, self.idx
        geo = ArmGeometry(a_contact=v[i.a_contact], r_payload=v[i.payload_radius],
                          r_link=G.r_link if v[i.cobot_link] else 0.0)
        if v[i.replay_dir]:
            source = ReplayedRig(ReplayReader(v[i.replay_dir]))
        else:
            sensors = layout(v[i.layout], v[i.width], v[i.height])
            if not -1 <= v[i.dead_sensor] < len(sensors):
                raise ValueError(f"dead_sensor = {v[i.dead_sensor]}: expected -1 (none) or a sensor index "
                                 f"0..{len(sensors) - 1}")
            dead = (v[i.dead_sensor],) if v[i.dead_sensor] >= 0 else ()
            rig = Rig(sensors, geo, None, v[i.noise_sigma], v[i.seed], dead)
            record = ReplayWriter(v[i.record_dir], sensors) if v[i.record_dir] else None
            source = SimulatedRig(rig, record)
        self.pipeline = LidarPipeline(source, {"geometry": geo})
        self.geo = geo
        self._write = self.output_writer(("phi1_est", "phi2_est", "x_elbow_est", "z_elbow_est", "x_hand_est",
                                          "z_hand_est", "valid", "n_points", "residual", "latency", "t_ref"))

    def step(self, t, dt):
        v, i = self.values, self.idx
        out = self.pipeline.step(t, v[i.phi1], v[i.phi2])
        if out is None:
            return
        e = out.estimate
        self._write((e.phi1, e.phi2, *e.points(self.geo), e.valid, e.n_points, e.residual, out.latency, e.t_ref))

    def terminate(self):
        rec = getattr(self.pipeline.source, "record", None)
        if rec is not None:
            rec.close()
