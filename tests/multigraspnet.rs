//! The learned planner through the server: untrained weights (GetModelInfo says so), both
//! grippers, the switching mask, and several frames batched through one forward.

mod common;

use common::*;
use futures::StreamExt;
use multigrasp::config::PlannerKind;
use multigrasp_api::v1 as pb;

fn config() -> multigrasp::Config {
    let mut c = test_config();
    c.planner.kind = PlannerKind::Multigraspnet;
    // A narrow untrained network keeps the test fast; the full width is benchmarked.
    c.planner.multigraspnet.random_init = true;
    c.planner.multigraspnet.width_multiplier = 0.25;
    c.batcher.max_batch_size = 4;
    c.batcher.max_queue_delay_us = 200_000;
    c
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn multigraspnet_serves_both_grippers_and_the_switching_mask() {
    let server = start_server(&config()).await;
    let mut c = client(server.addr).await;
    let info = c.get_model_info(pb::GetModelInfoRequest {}).await.unwrap().into_inner();
    assert_eq!(info.planner, "multigraspnet");
    assert!(info.has_selector);
    assert!(info.parameter_count > 100_000, "{}", info.parameter_count);
    assert_eq!(info.weights_sha256.len(), 64);
    assert!(info.provenance.contains("UNTRAINED"), "{}", info.provenance);
    assert_eq!(info.default_switching, pb::SwitchingPolicy::Learned as i32);

    let mut req = cloud_request("mgn", 1, &scene_points(5_000, 2));
    req.options = Some(pb::PlanOptions { return_maps: true, collision_check: Some(false), ..Default::default() });
    let mut stream = c.plan(req).await.unwrap().into_inner();
    let mut kinds = Vec::new();
    while let Some(ev) = stream.next().await {
        match ev.unwrap().event.unwrap() {
            pb::plan_event::Event::Maps(m) => {
                assert_eq!(m.num_points, 5_000);
                assert_eq!(m.gripper_u8.len(), 5_000);
                assert_eq!(m.objectness_le_f32.len(), 5_000 * 4);
                kinds.push("maps");
            }
            pb::plan_event::Event::VacuumGrasps(_) => kinds.push("vacuum"),
            pb::plan_event::Event::ParallelGrasps(_) => kinds.push("parallel"),
            pb::plan_event::Event::Switching(s) => {
                assert_eq!(s.policy, pb::SwitchingPolicy::Learned as i32);
                kinds.push("switching");
            }
            pb::plan_event::Event::Summary(s) => {
                assert!(s.stages.iter().any(|t| t.stage == "model"));
                kinds.push("summary");
            }
        }
    }
    assert_eq!(kinds, ["maps", "vacuum", "parallel", "switching", "summary"]);

    // Four frames of one stream fill one batch.
    let frames: Vec<_> = (0..4).map(|s| cloud_request(&format!("b{s}"), s, &scene_points(3_000, s))).collect();
    let answers = plan_stream_all(&mut c, frames).await;
    assert_eq!(answers.len(), 4);
    for (s, a) in answers.iter().enumerate() {
        assert_eq!(a.sequence, s as u64);
        assert!(a.error.is_none(), "{:?}", a.error);
    }
    assert!(answers.iter().any(|a| a.summary.as_ref().unwrap().batch_size > 1), "no frame was batched");
    server.shutdown().await.unwrap();
}

/// `serve` with no flags: the default configuration serves the embedded trained model, and
/// `GetModelInfo` reports its checksum and training provenance.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn default_config_serves_the_embedded_trained_model() {
    let mut c = multigrasp::Config::default();
    c.server.listen = std::net::SocketAddr::from(([127, 0, 0, 1], 0));
    c.server.metrics_enabled = false;
    assert_eq!(c.planner.kind, PlannerKind::Multigraspnet);
    let server = start_server(&c).await;
    let mut cl = client(server.addr).await;
    let info = cl.get_model_info(pb::GetModelInfoRequest {}).await.unwrap().into_inner();
    assert_eq!(info.planner, "multigraspnet");
    assert!(!info.provenance.contains("UNTRAINED"), "{}", info.provenance);
    assert!(info.provenance.contains("multigrasp train"), "{}", info.provenance);
    assert!(info.provenance.contains("embedded:models/multigraspnet-default"), "{}", info.provenance);
    let manifest: serde_json::Value = serde_json::from_str(multigrasp::planner::DEFAULT_MANIFEST).unwrap();
    assert_eq!(info.weights_sha256, manifest["weights_sha256"].as_str().unwrap());

    let req = cloud_request("default", 1, &scene_points(8_000, 3));
    let mut stream = cl.plan(req).await.unwrap().into_inner();
    let mut results = 0;
    while let Some(ev) = stream.next().await {
        if let pb::plan_event::Event::Summary(_) = ev.unwrap().event.unwrap() {
            results += 1;
        }
    }
    assert_eq!(results, 1);
}
