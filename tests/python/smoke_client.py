"""Cross-language smoke test: a Python grpcio client generated from proto/ calls the server.

Usage: smoke_client.py HOST:PORT GENERATED_DIR
Checks Plan (event order), PlanStream (one answer per frame, in order, per-frame error),
GetModelInfo, grpc.health.v1 Check (SERVING) and reflection (lists the service).
"""
import struct
import sys

import grpc
from grpc_health.v1 import health_pb2, health_pb2_grpc
from grpc_reflection.v1alpha import reflection_pb2, reflection_pb2_grpc

addr, gen_dir = sys.argv[1], sys.argv[2]
sys.path.insert(0, gen_dir)
from multigrasp.v1 import planner_pb2 as pb  # noqa: E402
from multigrasp.v1 import planner_pb2_grpc as pb_grpc  # noqa: E402


def table_with_box():
    pts = []
    for i in range(60):
        for j in range(60):
            pts.append((-0.15 + i * 0.005, -0.15 + j * 0.005, 0.6))
    for i in range(30):
        for j in range(20):
            pts.append((-0.03 + i * 0.002, -0.02 + j * 0.002, 0.55))
    return b"".join(struct.pack("<3f", *p) for p in pts)


def main():
    channel = grpc.insecure_channel(addr, options=[("grpc.max_receive_message_length", 64 << 20)])
    stub = pb_grpc.GraspPlannerStub(channel)
    cloud = pb.PointCloud(xyz_le_f32=table_with_box())

    events = list(stub.Plan(pb.PlanRequest(frame_id="py-1", sequence=1, cloud=cloud), timeout=30))
    kinds = [e.WhichOneof("event") for e in events]
    assert kinds == ["vacuum_grasps", "parallel_grasps", "switching", "summary"], kinds
    vac = events[0].vacuum_grasps.grasps
    assert len(vac) > 0, "no vacuum grasp on the box top"
    assert all(e.frame_id == "py-1" and e.sequence == 1 for e in events)

    frames = [
        pb.PlanRequest(frame_id="s0", sequence=0, cloud=cloud),
        pb.PlanRequest(frame_id="s1", sequence=1, cloud=pb.PointCloud(xyz_le_f32=b"\x00" * 13)),
        pb.PlanRequest(frame_id="s2", sequence=2, cloud=cloud),
    ]
    answers = list(stub.PlanStream(iter(frames), timeout=30))
    assert [(a.frame_id, a.sequence) for a in answers] == [("s0", 0), ("s1", 1), ("s2", 2)]
    assert answers[1].error.code == grpc.StatusCode.INVALID_ARGUMENT.value[0], answers[1].error
    assert answers[1].error.field == "cloud.xyz_le_f32"
    assert not answers[0].HasField("error") and answers[2].HasField("recommended_pick")

    info = stub.GetModelInfo(pb.GetModelInfoRequest(), timeout=10)
    assert info.planner, info

    health = health_pb2_grpc.HealthStub(channel)
    status = health.Check(health_pb2.HealthCheckRequest(service="multigrasp.v1.GraspPlanner"), timeout=10)
    assert status.status == health_pb2.HealthCheckResponse.SERVING, status

    refl = reflection_pb2_grpc.ServerReflectionStub(channel)
    resp = next(refl.ServerReflectionInfo(iter([reflection_pb2.ServerReflectionRequest(list_services="")]), timeout=10))
    names = [s.name for s in resp.list_services_response.service]
    assert "multigrasp.v1.GraspPlanner" in names, names

    print(f"python smoke: OK ({len(vac)} vacuum grasps, planner {info.planner}, services {names})")


if __name__ == "__main__":
    main()
