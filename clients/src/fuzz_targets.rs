//! Fuzzing entry points of the planner client and the cell, shared by the bounded stable test
//! (`clients/tests/fuzz_client.rs`) and the libFuzzer targets under `fuzz/` (the robot
//! protocol's are in `arm_server::fuzz_targets`): target strings, bearer-token files, and a
//! planner's grasps turned into robot picks.

use multigrasp_api::v1 as pb;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use prost::Message;
use tonic::metadata::AsciiMetadataValue;

use crate::cell::candidates::{from_grasp, nearest_equivalent};
use crate::planner::target::Target;
use crate::planner::{BearerToken, ClientConfig, ClientError, PlannerClient};

/// A target string (`--planner`, `ClientConfig.targets`): parsed, and for a fixed endpoint the
/// client built on it (connections are lazy, nothing is dialled): either a client whose one
/// endpoint is the string itself, or a typed error naming it. `dns:///` names are parsed only
/// (resolving would reach the network): a host and a port in 1..=65535.
pub fn client_target(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else { return };
    let target = match Target::parse(text) {
        Ok(t) => t,
        Err(e) => return assert!(matches!(e, ClientError::Target { .. }), "{e:?}"),
    };
    let _ = target.host();
    match &target {
        Target::Dns { host, port } => {
            assert!(!host.is_empty() && *port > 0, "{text:?} gave {target:?}");
            assert_eq!(target.host().as_deref(), Some(host.as_str()));
        }
        Target::Fixed { uri } => {
            assert_eq!(uri, text);
            assert_eq!(target.is_https(), text.starts_with("https://"));
            // A runtime per case: dropping it ends the client's background prober with it.
            let Ok(rt) = tokio::runtime::Builder::new_current_thread().enable_all().build() else { return };
            let built = rt.block_on(PlannerClient::with_config(ClientConfig::new([text])));
            match built {
                Ok(client) => {
                    let endpoints: Vec<String> = client.endpoints().into_iter().map(|e| e.uri).collect();
                    assert_eq!(endpoints, [text], "{text:?}");
                }
                Err(e) => assert!(matches!(e, ClientError::Endpoint { .. } | ClientError::Tls { .. }), "{text:?}: {e:?}"),
            }
        }
    }
}

/// A bearer-token file's contents (`--token-file`, a mounted secret): refused with a typed
/// error, or a token whose `authorization` header is a valid gRPC metadata value made of the
/// trimmed contents.
pub fn client_token(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else { return };
    match BearerToken::new(text) {
        Ok(token) => {
            let header = token.header_value();
            assert_eq!(header.strip_prefix("Bearer "), Some(text.trim()));
            assert!(AsciiMetadataValue::try_from(header.as_str()).is_ok(), "an accepted token is not a header value: {text:?}");
        }
        Err(e) => assert!(matches!(e, ClientError::Config { field: "token", .. }), "{e:?}"),
    }
}

/// Camera-to-base poses of [`pick_candidates`]: none, overhead, tilted off to the side.
fn camera_poses() -> [Isometry3<f64>; 3] {
    [
        Isometry3::identity(),
        Isometry3::from_parts(Translation3::new(0.0, 0.0, 0.6), UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)),
        Isometry3::from_parts(Translation3::new(0.4, -0.3, 0.8), UnitQuaternion::from_euler_angles(2.5, 0.3, -0.7)),
    ]
}

/// A planner answer (`FramePlan` bytes after a camera-pose selector byte) as the cell turns its
/// grasps into picks: each grasp a pick with a finite TCP pose, grasp point and opening (and
/// a finite nearest equivalent wrist orientation), or a typed refusal.
pub fn pick_candidates(data: &[u8]) {
    let Some((&sel, body)) = data.split_first() else { return };
    let Ok(plan) = pb::FramePlan::decode(body) else { return };
    let camera = camera_poses()[sel as usize % 3];
    let grasps = plan.parallel_grasps.iter().chain(&plan.vacuum_grasps).chain(plan.recommended_pick.iter());
    for g in grasps.chain(plan.switching.iter().flat_map(|s| s.ranked_picks.iter())) {
        let Ok(c) = from_grasp(g, &camera) else { continue };
        let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
        assert!(finite(c.tcp.translation.vector.as_slice()) && finite(c.tcp.rotation.coords.as_slice()), "{c:?} from {g:?}");
        assert!(finite(c.point.coords.as_slice()) && c.width.is_finite() && c.width >= 0.0, "{c:?} from {g:?}");
        let wrist = nearest_equivalent(&c, &UnitQuaternion::identity());
        assert!(finite(wrist.rotation.coords.as_slice()) && (wrist.rotation.coords.norm() - 1.0).abs() < 1e-6, "{wrist:?}");
    }
}

/// Seeds of the client targets.
pub mod seeds {
    pub fn client_target() -> Vec<Vec<u8>> {
        [
            "http://127.0.0.1:50051",
            "https://planner.cell.local:8443/",
            "dns:///planner.default.svc.cluster.local:50051",
            "dns:[::1]:7",
            "http://[::1]:50051",
        ]
        .iter()
        .map(|s| s.as_bytes().to_vec())
        .collect()
    }

    pub fn client_token() -> Vec<Vec<u8>> {
        ["9c1f0d3b2a8e4f6b7c5d\n", "  plan-token-0123456789\r\n", "a b", ""].iter().map(|s| s.as_bytes().to_vec()).collect()
    }

    /// The API crate's FramePlan seed behind each camera pose.
    pub fn pick_candidates() -> Vec<Vec<u8>> {
        let plan = multigrasp_api::fuzz_targets::seeds::frame_plan_bytes().swap_remove(0);
        (0..3u8).map(|sel| [vec![sel], plan.clone()].concat()).collect()
    }
}
