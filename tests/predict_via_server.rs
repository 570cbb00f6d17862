//! `multigrasp predict --server`: streaming a dataset through a running server writes the
//! same prediction files, byte for byte, as planning in-process.

mod common;

use std::path::Path;
use std::time::Duration;

use common::*;
use multigrasp::planner::build_planner;
use multigrasp::predict::{predict_dataset, predict_dataset_via_server};
use multigrasp_clients::planner::{ClientConfig, PlannerClient};
use multigrasp_sim::dataset::{DatasetConfig, DatasetWriter};
use multigrasp_sim::scene::SceneSplit;

/// Every file under `dir`, relative path → bytes, sorted.
fn files(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                let rel = p.strip_prefix(dir).unwrap().display().to_string();
                out.push((rel, std::fs::read(&p).unwrap()));
            }
        }
    }
    out.sort();
    out
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn in_process_and_via_server_predictions_are_identical() {
    let data = tempfile::tempdir().unwrap();
    // A tiny dataset: one test scene of few objects, two views, coarse labels.
    let cfg = DatasetConfig { views_per_scene: 2, ..DatasetConfig::preview() };
    let camera = cfg.cameras[0];
    let data_path = data.path().to_path_buf();
    tokio::task::spawn_blocking(move || {
        let (w, _) = DatasetWriter::create(&data_path, cfg, false).unwrap();
        w.generate(&[SceneSplit::TestSeen], 1).unwrap();
    })
    .await
    .unwrap();
    let splits = [SceneSplit::TestSeen];
    let config = test_config();

    let local = tempfile::tempdir().unwrap();
    let (d, l) = (data.path().to_path_buf(), local.path().to_path_buf());
    let min_points = config.limits.min_points as usize;
    let mut planner = build_planner(&config).unwrap();
    let n_local =
        tokio::task::spawn_blocking(move || predict_dataset(planner.as_mut(), &d, &splits, camera, &l, min_points)).await.unwrap().unwrap();

    let server = start_server(&config).await;
    let client = PlannerClient::with_config(ClientConfig::new([format!("http://{}", server.addr)]).with_deadline(Duration::from_secs(60)))
        .await
        .unwrap();
    let remote = tempfile::tempdir().unwrap();
    let n_remote = predict_dataset_via_server(&client, data.path(), &splits, camera, remote.path()).await.unwrap();
    server.shutdown().await.unwrap();

    assert_eq!((n_local, n_remote), (2, 2));
    let (a, b) = (files(local.path()), files(remote.path()));
    assert_eq!(a.len(), 4, "parallel and vacuum files for two views: {:?}", a.iter().map(|f| &f.0).collect::<Vec<_>>());
    assert!(a.iter().any(|(_, bytes)| bytes.len() > 128), "some grasps were predicted");
    assert_eq!(a.iter().map(|f| &f.0).collect::<Vec<_>>(), b.iter().map(|f| &f.0).collect::<Vec<_>>());
    for ((name, x), (_, y)) in a.iter().zip(&b) {
        assert!(x == y, "{name} differs between in-process and via-server predictions");
    }
}
