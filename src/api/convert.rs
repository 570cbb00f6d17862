//! Plan outcomes encoded into proto answers; requests are validated by
//! `multigrasp_api::request`.

use multigrasp_api::grasps::{object_id_to_wire, parallel_to_wire, vacuum_to_wire};
use multigrasp_api::v1 as pb;
use multigrasp_geometry::grasp::{GripperKind, ParallelGrasp, VacuumGrasp};
use multigrasp_geometry::nalgebra::Isometry3;

use crate::config::{BatcherConfig, Limits};
use crate::frame::{Frame, SwitchingPolicy};
use crate::plan::{GraspMaps, InstanceDecision, Pick, PlanOutcome, Switching};
use crate::planner::PlannerInfo;
use crate::postprocess::{Rejections, SupportSource, Supports};

pub fn gripper_type(g: GripperKind) -> pb::GripperType {
    match g {
        GripperKind::Parallel => pb::GripperType::Parallel,
        GripperKind::Vacuum => pb::GripperType::Vacuum,
    }
}

pub fn switching_policy(p: SwitchingPolicy) -> pb::SwitchingPolicy {
    match p {
        SwitchingPolicy::Learned => pb::SwitchingPolicy::Learned,
        SwitchingPolicy::ZScore => pb::SwitchingPolicy::Zscore,
        SwitchingPolicy::None => pb::SwitchingPolicy::None,
    }
}

pub fn pick(p: &Pick, camera_to_base: Option<&Isometry3<f32>>) -> pb::Grasp {
    match p {
        Pick::Parallel(g) => parallel_to_wire(g, camera_to_base),
        Pick::Vacuum(g) => vacuum_to_wire(g, camera_to_base),
    }
}

pub fn grasp_set_parallel(grasps: &[ParallelGrasp], t: Option<&Isometry3<f32>>) -> pb::GraspSet {
    pb::GraspSet { gripper: pb::GripperType::Parallel as i32, grasps: grasps.iter().map(|g| parallel_to_wire(g, t)).collect() }
}

pub fn grasp_set_vacuum(grasps: &[VacuumGrasp], t: Option<&Isometry3<f32>>) -> pb::GraspSet {
    pb::GraspSet { gripper: pb::GripperType::Vacuum as i32, grasps: grasps.iter().map(|g| vacuum_to_wire(g, t)).collect() }
}

fn le_f32(values: impl Iterator<Item = f32>) -> Vec<u8> {
    values.flat_map(f32::to_le_bytes).collect()
}

pub fn maps(m: &GraspMaps) -> pb::GraspMaps {
    pb::GraspMaps {
        num_points: m.points.len() as u32,
        points_xyz_le_f32: le_f32(m.points.iter().flatten().copied()),
        objectness_le_f32: le_f32(m.objectness.iter().copied()),
        parallel_graspness_le_f32: le_f32(m.parallel_graspness.iter().copied()),
        vacuum_graspness_le_f32: le_f32(m.vacuum_graspness.iter().copied()),
        gripper_u8: m
            .gripper
            .iter()
            .map(|g| match g {
                None => 0,
                Some(GripperKind::Parallel) => 1,
                Some(GripperKind::Vacuum) => 2,
            })
            .collect(),
        instance_le_i32: m.instance.iter().flat_map(|i| object_id_to_wire(*i).to_le_bytes()).collect(),
        support_u8: m.support.iter().map(|s| s.map_or(0, |k| k.saturating_add(1))).collect(),
    }
}

fn support_report(s: &Supports) -> pb::SupportReport {
    let source = match s.source {
        SupportSource::None => pb::SupportSource::None,
        SupportSource::Estimated => pb::SupportSource::Estimated,
        SupportSource::Given => pb::SupportSource::Given,
    };
    pb::SupportReport {
        source: source as i32,
        surfaces: s
            .planes
            .iter()
            .map(|f| pb::SupportSurface {
                normal: Some(pb::Vec3 { x: f.plane.normal.x, y: f.plane.normal.y, z: f.plane.normal.z }),
                offset: f.plane.offset,
                inliers: f.inliers as u32,
            })
            .collect(),
    }
}

fn rejections(r: &Rejections) -> pb::SafetyRejections {
    pb::SafetyRejections {
        below_support: r.below_support,
        behind_surface: r.behind_surface,
        on_support: r.on_support,
        empty_jaws: r.empty_jaws,
    }
}

fn instance_decision(d: &InstanceDecision) -> pb::InstanceDecision {
    pb::InstanceDecision {
        object_id: d.object_id as i32,
        gripper: gripper_type(d.gripper) as i32,
        num_points: d.num_points,
        confidence: d.confidence,
        fallback: d.fallback,
    }
}

pub fn switching(s: &Switching, t: Option<&Isometry3<f32>>) -> pb::SwitchingResult {
    pb::SwitchingResult {
        policy: switching_policy(s.policy) as i32,
        instances: s.instances.iter().map(instance_decision).collect(),
        ranked_picks: s.ranked_picks.iter().map(|p| pick(p, t)).collect(),
        recommended_pick: s.recommended().map(|p| pick(p, t)),
    }
}

/// Batching facts of a computed frame, for the summary.
pub struct SummaryFacts<'a> {
    pub planner: &'a str,
    pub batch_size: usize,
    pub queue_ms: f32,
    pub total_ms: f32,
}

pub fn summary(frame: &Frame, outcome: &PlanOutcome, facts: &SummaryFacts<'_>) -> pb::PlanSummary {
    pb::PlanSummary {
        frame_id: frame.frame_id.clone(),
        sequence: frame.sequence,
        input_points: frame.input_points as u32,
        dropped_points: frame.dropped_points as u32,
        used_points: outcome.used_points as u32,
        num_parallel: outcome.parallel.len() as u32,
        num_vacuum: outcome.vacuum.len() as u32,
        batch_size: facts.batch_size as u32,
        queue_ms: facts.queue_ms,
        total_ms: facts.total_ms,
        stages: outcome
            .timings
            .stages
            .iter()
            .map(|(s, d)| pb::StageTiming { stage: (*s).to_string(), ms: d.as_secs_f32() * 1e3 })
            .collect(),
        planner: facts.planner.to_string(),
        support: Some(support_report(&outcome.safety.supports)),
        parallel_rejected: Some(rejections(&outcome.safety.parallel)),
        vacuum_rejected: Some(rejections(&outcome.safety.vacuum)),
    }
}

/// The whole answer of a frame as one `FramePlan`.
pub fn frame_plan(frame: &Frame, outcome: &PlanOutcome, facts: &SummaryFacts<'_>) -> pb::FramePlan {
    let t = frame.camera_to_base.as_ref();
    let switching = switching(&outcome.switching, t);
    pb::FramePlan {
        frame_id: frame.frame_id.clone(),
        sequence: frame.sequence,
        error: None,
        parallel_grasps: outcome.parallel.iter().map(|g| parallel_to_wire(g, t)).collect(),
        vacuum_grasps: outcome.vacuum.iter().map(|g| vacuum_to_wire(g, t)).collect(),
        recommended_pick: switching.recommended_pick,
        switching: Some(switching),
        maps: outcome.maps.as_ref().map(maps),
        summary: Some(summary(frame, outcome, facts)),
    }
}

pub fn model_info(info: &PlannerInfo, limits: &Limits, batcher: &BatcherConfig) -> pb::ModelInfo {
    pb::ModelInfo {
        planner: info.name.clone(),
        version: info.version.clone(),
        parameter_count: info.parameter_count,
        grippers: info.grippers.iter().map(|g| gripper_type(*g) as i32).collect(),
        limits: Some(pb::InputLimits {
            max_points: limits.max_points,
            max_message_bytes: limits.max_message_bytes as u64,
            max_depth_pixels: limits.max_depth_pixels,
            min_points: limits.min_points,
            sample_points: info.sample_points as u32,
            default_max_grasps: limits.default_max_grasps,
            max_grasps: limits.max_grasps,
        }),
        weights_sha256: info.weights_sha256.clone().unwrap_or_default(),
        has_selector: info.has_selector,
        provenance: info.provenance.clone(),
        default_switching: switching_policy(info.default_switching) as i32,
        max_batch_size: batcher.max_batch_size as u32,
        queue_capacity: batcher.queue_capacity as u32,
    }
}
