"""A client this project did not write: Python grpcio stubs generated from proto/ at run
time, making the unary calls and holding a teleop stream against a running server.

    grpc_client.py --grpc HOST:PORT --teleop HOST:PORT --frame IMAGE.jpg [--ca CA.pem --token TOKEN]

With --ca the channels are TLS (the server's name checked as `localhost`); with --token
every call sends `authorization: Bearer TOKEN`.

Exits non-zero (with the failed check) if anything is off; prints a JSON summary.
"""

import argparse
import json
import pathlib
import queue
import sys
import tempfile

import grpc
from grpc_health.v1 import health_pb2, health_pb2_grpc
from grpc_tools import protoc

ROOT = pathlib.Path(__file__).resolve().parents[2]


def generate(out: pathlib.Path) -> None:
    protos = sorted(str(p.relative_to(ROOT / "proto")) for p in (ROOT / "proto").rglob("*.proto"))
    include = pathlib.Path(protoc.__file__).parent / "_proto"
    code = protoc.main(
        ["protoc", f"-I{ROOT / 'proto'}", f"-I{include}", f"--python_out={out}", f"--grpc_python_out={out}"]
        + protos
    )
    if code != 0:
        sys.exit(f"protoc failed ({code})")
    sys.path.insert(0, str(out))


def check(ok: bool, what: str) -> None:
    if not ok:
        sys.exit(f"FAILED: {what}")


def arm(pb):
    k = lambda n, x, y, z: pb.Keypoint3(name=n, x=x, y=y, z=z)
    return [
        k("left_shoulder", 0.2, -0.5, 0.0),
        k("right_shoulder", -0.2, -0.5, 0.0),
        k("left_hip", 0.1, 0.0, 0.0),
        k("right_hip", -0.1, 0.0, 0.0),
        k("right_elbow", -0.22, -0.3, -0.2),
        k("right_wrist", -0.25, -0.35, -0.45),
    ]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--grpc", required=True)
    ap.add_argument("--teleop", required=True)
    ap.add_argument("--frame", required=True)
    ap.add_argument("--ca", help="PEM CA: connect over TLS")
    ap.add_argument("--token", help="an API key token (posebridge keys create)")
    args = ap.parse_args()
    md = [("authorization", f"Bearer {args.token}")] if args.token else None

    def channel_to(addr):
        if not args.ca:
            return grpc.insecure_channel(addr)
        creds = grpc.ssl_channel_credentials(root_certificates=pathlib.Path(args.ca).read_bytes())
        return grpc.secure_channel(addr, creds, options=[("grpc.ssl_target_name_override", "localhost")])

    summary = {}
    with tempfile.TemporaryDirectory() as tmp:
        generate(pathlib.Path(tmp))
        from posebridge.v1 import common_pb2 as pb
        from posebridge.v1 import inference_pb2 as inf
        from posebridge.v1 import inference_pb2_grpc as inf_grpc
        from posebridge.v1 import teleop_pb2 as tel
        from posebridge.v1 import teleop_pb2_grpc as tel_grpc

        with channel_to(args.grpc) as channel:
            health = health_pb2_grpc.HealthStub(channel).Check(health_pb2.HealthCheckRequest(service=""))
            check(health.status == health_pb2.HealthCheckResponse.SERVING, "health SERVING")
            stub = inf_grpc.InferenceStub(channel)
            robots = stub.ListRobots(inf.ListRobotsRequest(), metadata=md)
            summary["robots"] = [r.name for r in robots.robots]
            so101 = next(r for r in robots.robots if r.name == "so101")
            # The controller reports the robot's measured state; here: at home, at rest.
            measured = pb.RobotState(
                positions=[j.home for j in so101.joints], velocities=[0.0] * len(so101.joints)
            )
            check("ur5e" in summary["robots"], "ur5e listed")
            filled = stub.FillKeypoints(
                inf.FillKeypointsRequest(keypoints=arm(pb), command=pb.CommandRequest(robot="ur5e")), metadata=md
            )
            check(len(filled.command.positions) == 6, "a six-joint command")
            frame = pathlib.Path(args.frame).read_bytes()
            analysed = stub.AnalyzeFrame(inf.AnalyzeFrameRequest(image=pb.Image(encoded=frame)), metadata=md)
            check(len(analysed.people) == 1 and len(analysed.people[0].keypoints) == 33, "one person, 33 keypoints")
            summary["nose"] = [analysed.people[0].keypoints[0].x, analysed.people[0].keypoints[0].y]
            bad = arm(pb)
            bad[4].x = float("nan")
            try:
                stub.FillKeypoints(inf.FillKeypointsRequest(keypoints=bad), metadata=md)
                check(False, "NaN refused")
            except grpc.RpcError as e:
                check(e.code() == grpc.StatusCode.INVALID_ARGUMENT, f"INVALID_ARGUMENT, got {e.code()}")
                field = dict(e.trailing_metadata()).get("posebridge-field")
                check(field == "keypoints[4].x", f"the field named, got {field}")
            try:
                stub.FillKeypoints(
                    inf.FillKeypointsRequest(keypoints=arm(pb), command=pb.CommandRequest(robot="nope")), metadata=md
                )
                check(False, "unknown robot refused")
            except grpc.RpcError as e:
                check(e.code() == grpc.StatusCode.NOT_FOUND, f"NOT_FOUND, got {e.code()}")

        with channel_to(args.teleop) as channel:
            outbox = queue.Queue()
            # A patient watchdog (the server allows up to 1 s): only frame replies are expected here.
            outbox.put(
                tel.TeleopRequest(
                    config=tel.SessionConfig(
                        robot="so101", client_id="python", hold_timeout_ms=1000, robot_state=measured
                    )
                )
            )

            def requests():
                while True:
                    m = outbox.get()
                    if m is None:
                        return
                    yield m

            replies = tel_grpc.TeleopStub(channel).Stream(requests(), metadata=md)
            first = next(replies)
            check(first.WhichOneof("msg") == "started", "SessionStarted first")
            check(list(first.started.joint_names)[-1] == "gripper", "so101 joints")
            period_us = first.started.period_us
            check(period_us > 0, "a control period")
            seqs, inputs, tracked, execute_at = [], [], [], []
            for i in range(1, 6):
                outbox.put(tel.TeleopRequest(frame=tel.FrameInput(image=pb.Image(encoded=frame), capture_time_us=i)))
                while True:
                    r = next(replies)
                    if r.WhichOneof("msg") != "command":
                        continue
                    seqs.append(r.command.seq)
                    execute_at.append(r.command.execute_at_us)
                    # Commands between inputs (capture time 0) keep the schedule steady.
                    if r.command.capture_time_us != 0:
                        check(r.command.capture_time_us == i, "capture time echoed")
                        inputs.append(i)
                        tracked.append(r.command.tracked)
                        break
            check(all(a < b for a, b in zip(seqs, seqs[1:])), f"seq order {seqs}")
            steps = [b - a for a, b in zip(execute_at, execute_at[1:])]
            check(all(s > 0 and s % period_us == 0 for s in steps), f"execution times {steps}")
            check(tracked[1:] == [True] * 4, f"tracked after the first frame {tracked}")
            outbox.put(tel.TeleopRequest(estop=tel.EStop(reason="python")))
            saw_estop = False
            while True:
                r = next(replies)
                if r.WhichOneof("msg") == "event" and r.event.kind == tel.SessionEvent.KIND_ESTOP:
                    saw_estop = True
                if r.WhichOneof("msg") == "command" and "estop" in r.command.status:
                    break
            check(saw_estop, "an ESTOP event")
            outbox.put(None)
            replies.cancel()
            summary["stream"] = {"inputs": inputs, "tracked": tracked}
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
