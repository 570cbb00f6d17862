//! Requests validated into [`Frame`]s: every refusal names the field and the reason, with
//! the status code its meaning deserves ([`RequestError`]). What a planner serves (its name,
//! grippers and selector head) comes in as [`Served`], the limits as [`Limits`].

use multigrasp_geometry::Point;
use multigrasp_geometry::camera::CameraIntrinsics;
use multigrasp_geometry::depth::{Aabb, CropFrame, DepthConfig, Intrinsics, depth_to_cloud};
use multigrasp_geometry::grasp::GripperKind;
use multigrasp_geometry::nalgebra::{Isometry3, Vector3};
use multigrasp_geometry::plane::Plane;

use crate::cloud::{XYZ_BYTES, xyz_points};
use crate::error::RequestError;
use crate::frame::{ApproachLimit, Frame, GripperSet, PlanOptions, SwitchingPolicy, Workspace};
use crate::limits::Limits;
use crate::pose;
use crate::v1 as pb;

/// What the planner behind the API serves, for the checks that depend on it.
#[derive(Clone, Copy, Debug)]
pub struct Served<'a> {
    pub planner: &'a str,
    pub grippers: &'a [GripperKind],
    /// Whether `SWITCHING_POLICY_LEARNED` is available (a gripper-selector head).
    pub has_selector: bool,
}

/// Validates a request into a frame for the planner `served` describes, under `limits`.
pub fn frame_from_request(req: pb::PlanRequest, limits: &Limits, served: &Served<'_>) -> Result<Frame, RequestError> {
    if req.frame_id.len() > limits.max_frame_id_bytes {
        return Err(RequestError::invalid(
            "frame_id",
            format!("{} bytes; at most {} allowed", req.frame_id.len(), limits.max_frame_id_bytes),
        ));
    }
    let camera_to_base = req.camera_to_base.as_ref().map(|p| pose::parse("camera_to_base", p)).transpose()?;
    // A camera farther from the base than any accepted point is from the camera is a corrupt
    // pose; bounding it keeps every base-frame coordinate (crop, supports) finite.
    if let Some(t) = camera_to_base.as_ref().map(|t| t.translation.vector)
        && t.iter().any(|v| v.abs() > limits.max_coordinate_m)
    {
        return Err(RequestError::invalid(
            "camera_to_base.translation",
            format!(
                "({}, {}, {}) m: every component must be within ±{} m (limits.max_coordinate_m)",
                t.x, t.y, t.z, limits.max_coordinate_m
            ),
        ));
    }
    let workspace = req.workspace.as_ref().map(|w| workspace(w, camera_to_base.as_ref())).transpose()?;
    let options = options(req.options.as_ref(), limits, served)?;
    let known_supports = known_supports(&req.known_supports, camera_to_base.as_ref(), limits)?;
    let ((points, input_points), field, camera) = match req.input {
        None => return Err(RequestError::invalid("input", "exactly one of `cloud` or `depth` must be set")),
        Some(pb::plan_request::Input::Cloud(c)) => {
            let camera = cloud_camera(&c, limits)?;
            (cloud_points(&c.xyz_le_f32, limits)?, "cloud.xyz_le_f32", camera)
        }
        Some(pb::plan_request::Input::Depth(d)) => {
            let (points, camera) = depth_points(&d, limits)?;
            (points, "depth.depth_le_u16", Some(camera))
        }
    };
    // A finite but absurd coordinate (a flipped exponent bit) is a corrupt frame: refused by
    // name here, for every planner, rather than failing inside one.
    if let Some((i, p)) = points.iter().enumerate().find(|(_, p)| p.iter().any(|v| v.abs() > limits.max_coordinate_m)) {
        let what = if field == "cloud.xyz_le_f32" { "finite point" } else { "point from a valid pixel" };
        return Err(RequestError::invalid(
            field,
            format!(
                "{what} {i} is ({}, {}, {}) m: every coordinate must be within ±{} m (limits.max_coordinate_m)",
                p[0], p[1], p[2], limits.max_coordinate_m
            ),
        ));
    }
    let dropped_points = input_points - points.len();
    if points.len() < limits.min_points as usize {
        return Err(RequestError::invalid(
            field,
            format!(
                "only {} finite points ({} dropped as NaN/Inf or invalid depth); at least {} are needed",
                points.len(),
                dropped_points,
                limits.min_points
            ),
        ));
    }
    Ok(Frame {
        frame_id: req.frame_id,
        sequence: req.sequence,
        points,
        input_points,
        dropped_points,
        camera_to_base,
        camera,
        known_supports,
        workspace,
        options,
    })
}

/// Most known supports a request may carry (a bin's floor and four walls, and some more).
const MAX_KNOWN_SUPPORTS: usize = 8;

/// The request's known supports, moved from the base frame into the camera frame.
fn known_supports(
    planes: &[pb::SupportPlane],
    camera_to_base: Option<&Isometry3<f32>>,
    limits: &Limits,
) -> Result<Vec<Plane>, RequestError> {
    if planes.is_empty() {
        return Ok(Vec::new());
    }
    if planes.len() > MAX_KNOWN_SUPPORTS {
        return Err(RequestError::invalid("known_supports", format!("{} planes; at most {MAX_KNOWN_SUPPORTS} allowed", planes.len())));
    }
    let Some(camera_to_base) = camera_to_base else {
        return Err(RequestError::invalid("known_supports", "known supports are in the base frame and need camera_to_base"));
    };
    let base_to_camera = camera_to_base.inverse();
    planes
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let field = format!("known_supports[{i}]");
            let normal = pose::vector(&format!("{field}.normal"), p.normal.as_ref())?;
            // Within the coordinate range, so that the plane moved into the camera frame keeps
            // a finite offset.
            if !(p.offset.abs() <= limits.max_coordinate_m) {
                return Err(RequestError::invalid(
                    format!("{field}.offset"),
                    format!("{} m must be within ±{} m (limits.max_coordinate_m)", p.offset, limits.max_coordinate_m),
                ));
            }
            let plane = Plane::new(normal, p.offset)
                .ok_or_else(|| RequestError::invalid(format!("{field}.normal"), "must be non-zero, with a finite offset"))?;
            let in_camera = plane.transformed(&base_to_camera);
            // The camera must see the free side: a support facing away from it means a
            // flipped normal or a wrong camera_to_base.
            if !(in_camera.offset > 0.0) {
                return Err(RequestError::invalid(
                    field,
                    format!(
                        "the camera is {:.3} m below this support: its normal must point to the side the camera is on",
                        -in_camera.offset
                    ),
                ));
            }
            Ok(in_camera)
        })
        .collect()
}

/// The pinhole camera of a cloud, when the request names one.
fn cloud_camera(c: &pb::PointCloud, limits: &Limits) -> Result<Option<CameraIntrinsics>, RequestError> {
    let Some(k) = c.intrinsics.as_ref() else {
        if c.image_width != 0 || c.image_height != 0 {
            return Err(RequestError::invalid("cloud.intrinsics", "must be set when image_width or image_height is"));
        }
        return Ok(None);
    };
    if c.image_width == 0 {
        return Err(RequestError::invalid("cloud.image_width", "must be > 0 when intrinsics are set"));
    }
    if c.image_height == 0 {
        return Err(RequestError::invalid("cloud.image_height", "must be > 0 when intrinsics are set"));
    }
    // The free-space check allocates a z-buffer of this many pixels: the depth image's limit.
    let pixels = c.image_width as u64 * c.image_height as u64;
    if pixels > limits.max_depth_pixels {
        return Err(RequestError::too_large(
            "cloud.image_width",
            format!(
                "{}x{} = {pixels} pixels exceed the limit of {} (limits.max_depth_pixels)",
                c.image_width, c.image_height, limits.max_depth_pixels
            ),
        ));
    }
    intrinsics("cloud.intrinsics", k)?;
    Ok(Some(CameraIntrinsics { width: c.image_width, height: c.image_height, fx: k.fx, fy: k.fy, cx: k.cx, cy: k.cy }))
}

/// Checks pinhole intrinsics: finite positive focal lengths, a finite principal point.
fn intrinsics(field: &str, k: &pb::CameraIntrinsics) -> Result<(), RequestError> {
    for (name, v) in [("fx", k.fx), ("fy", k.fy)] {
        if !(v.is_finite() && v > 0.0) {
            return Err(RequestError::invalid(format!("{field}.{name}"), format!("{v} must be finite and > 0")));
        }
    }
    for (name, v) in [("cx", k.cx), ("cy", k.cy)] {
        if !v.is_finite() {
            return Err(RequestError::invalid(format!("{field}.{name}"), format!("{v} must be finite")));
        }
    }
    Ok(())
}

/// Parses packed little-endian xyz f32, dropping non-finite points.
fn cloud_points(bytes: &[u8], limits: &Limits) -> Result<(Vec<Point>, usize), RequestError> {
    const FIELD: &str = "cloud.xyz_le_f32";
    if bytes.is_empty() {
        return Err(RequestError::invalid(FIELD, "empty cloud: no points"));
    }
    if !bytes.len().is_multiple_of(XYZ_BYTES) {
        return Err(RequestError::invalid(
            FIELD,
            format!("byte length {} is not a multiple of 12 (three little-endian f32 per point)", bytes.len()),
        ));
    }
    let n = bytes.len() / XYZ_BYTES;
    if n > limits.max_points as usize {
        return Err(RequestError::too_large(FIELD, format!("{n} points exceed the limit of {}", limits.max_points)));
    }
    let points = xyz_points(bytes).filter(|p| p.iter().all(|v| v.is_finite())).collect();
    Ok((points, n))
}

fn depth_points(d: &pb::DepthImage, limits: &Limits) -> Result<((Vec<Point>, usize), CameraIntrinsics), RequestError> {
    if d.width == 0 {
        return Err(RequestError::invalid("depth.width", "must be > 0"));
    }
    if d.height == 0 {
        return Err(RequestError::invalid("depth.height", "must be > 0"));
    }
    let pixels = d.width as u64 * d.height as u64;
    if pixels > limits.max_depth_pixels {
        return Err(RequestError::too_large(
            "depth",
            format!("{}x{} = {pixels} pixels exceed the limit of {}", d.width, d.height, limits.max_depth_pixels),
        ));
    }
    let expected = pixels as usize * 2;
    if d.depth_le_u16.len() != expected {
        return Err(RequestError::invalid(
            "depth.depth_le_u16",
            format!("{} bytes, but {}x{} u16 pixels need {expected}", d.depth_le_u16.len(), d.width, d.height),
        ));
    }
    let k = d.intrinsics.as_ref().ok_or_else(|| RequestError::invalid("depth.intrinsics", "must be set"))?;
    intrinsics("depth.intrinsics", k)?;
    if !(d.depth_scale.is_finite() && d.depth_scale > 0.0) {
        return Err(RequestError::invalid(
            "depth.depth_scale",
            format!("{} must be finite and > 0 (raw units per metre, e.g. 1000)", d.depth_scale),
        ));
    }
    let raw: Vec<u16> = d.depth_le_u16.chunks_exact(2).map(|b| u16::from_le_bytes([b[0], b[1]])).collect();
    let intrinsics = Intrinsics { width: d.width, height: d.height, fx: k.fx as f64, fy: k.fy as f64, cx: k.cx as f64, cy: k.cy as f64 };
    let config = DepthConfig { units_per_metre: d.depth_scale as f64, ..DepthConfig::default() };
    let cloud = depth_to_cloud(&raw, &intrinsics, &config).map_err(|e| RequestError::invalid("depth", e.to_string()))?;
    let (points, _) = cloud.valid_points();
    let camera = CameraIntrinsics { width: d.width, height: d.height, fx: k.fx, fy: k.fy, cx: k.cx, cy: k.cy };
    Ok(((points, pixels as usize), camera))
}

fn workspace(w: &pb::WorkspaceBox, camera_to_base: Option<&Isometry3<f32>>) -> Result<Workspace, RequestError> {
    let min = pose::vector("workspace.min", w.min.as_ref())?;
    let max = pose::vector("workspace.max", w.max.as_ref())?;
    if (0..3).any(|a| min[a] >= max[a]) {
        return Err(RequestError::invalid("workspace", "min must be below max on every axis"));
    }
    let frame = match pb::Frame::try_from(w.frame) {
        Ok(pb::Frame::Unspecified | pb::Frame::Camera) => CropFrame::Camera,
        Ok(pb::Frame::Base) => match camera_to_base {
            Some(t) => CropFrame::Base { camera_to_base: *t },
            None => return Err(RequestError::invalid("workspace.frame", "FRAME_BASE needs camera_to_base")),
        },
        Err(_) => return Err(RequestError::invalid("workspace.frame", format!("unknown enum value {}", w.frame))),
    };
    Ok(Workspace { bbox: Aabb { min: [min.x, min.y, min.z], max: [max.x, max.y, max.z] }, frame })
}

fn options(o: Option<&pb::PlanOptions>, limits: &Limits, served: &Served<'_>) -> Result<PlanOptions, RequestError> {
    let mut opts = PlanOptions::with_defaults(limits.default_max_grasps as usize);
    let Some(o) = o else { return Ok(opts) };
    if !o.grippers.is_empty() {
        let mut set = GripperSet { parallel: false, vacuum: false };
        for (i, g) in o.grippers.iter().enumerate() {
            let field = format!("options.grippers[{i}]");
            let kind = match pb::GripperType::try_from(*g) {
                Ok(pb::GripperType::Parallel) => GripperKind::Parallel,
                Ok(pb::GripperType::Vacuum) => GripperKind::Vacuum,
                Ok(pb::GripperType::Unspecified) => {
                    return Err(RequestError::invalid(field, "GRIPPER_TYPE_UNSPECIFIED is not a gripper"));
                }
                Err(_) => return Err(RequestError::invalid(field, format!("unknown enum value {g}"))),
            };
            if !served.grippers.contains(&kind) {
                return Err(RequestError::precondition(field, format!("planner '{}' does not serve the {kind} gripper", served.planner)));
            }
            set.insert(kind);
        }
        opts.grippers = set;
    }
    if o.max_grasps_per_gripper > limits.max_grasps {
        return Err(RequestError::invalid(
            "options.max_grasps_per_gripper",
            format!("{} exceeds the limit of {}", o.max_grasps_per_gripper, limits.max_grasps),
        ));
    }
    if o.max_grasps_per_gripper > 0 {
        opts.max_grasps_per_gripper = o.max_grasps_per_gripper as usize;
    }
    if o.max_grasps_per_object > limits.max_grasps {
        return Err(RequestError::invalid(
            "options.max_grasps_per_object",
            format!("{} exceeds the limit of {}", o.max_grasps_per_object, limits.max_grasps),
        ));
    }
    opts.max_grasps_per_object = (o.max_grasps_per_object > 0).then_some(o.max_grasps_per_object as usize);
    opts.switching = match pb::SwitchingPolicy::try_from(o.switching) {
        Ok(pb::SwitchingPolicy::Unspecified) => None,
        Ok(pb::SwitchingPolicy::Learned) => {
            if !served.has_selector {
                return Err(RequestError::precondition(
                    "options.switching",
                    format!(
                        "SWITCHING_POLICY_LEARNED needs a gripper-selector head; planner '{}' has none (use ZSCORE or NONE)",
                        served.planner
                    ),
                ));
            }
            Some(SwitchingPolicy::Learned)
        }
        Ok(pb::SwitchingPolicy::Zscore) => Some(SwitchingPolicy::ZScore),
        Ok(pb::SwitchingPolicy::None) => Some(SwitchingPolicy::None),
        Err(_) => return Err(RequestError::invalid("options.switching", format!("unknown enum value {}", o.switching))),
    };
    if !(o.min_score.is_finite() && o.min_score >= 0.0) {
        return Err(RequestError::invalid("options.min_score", format!("{} must be finite and >= 0", o.min_score)));
    }
    opts.min_score = o.min_score;
    opts.collision_check = o.collision_check.unwrap_or(true);
    opts.return_maps = o.return_maps;
    opts.approach_limit = o.approach_limit.as_ref().map(approach_limit).transpose()?;
    Ok(opts)
}

fn approach_limit(l: &pb::ApproachLimit) -> Result<ApproachLimit, RequestError> {
    let r = l.reference.ok_or_else(|| RequestError::invalid("options.approach_limit.reference", "missing"))?;
    let v = Vector3::new(r.x, r.y, r.z);
    let n = v.norm();
    if !(n.is_finite() && n > 1e-6) {
        return Err(RequestError::invalid(
            "options.approach_limit.reference",
            format!("({}, {}, {}) must be finite and non-zero", r.x, r.y, r.z),
        ));
    }
    let angle = |field: &'static str, a: f32| {
        if !(a.is_finite() && (0.0..=std::f32::consts::PI).contains(&a)) {
            return Err(RequestError::invalid(field, format!("{a} rad must be in [0, pi]")));
        }
        Ok((a > 0.0).then_some(a))
    };
    Ok(ApproachLimit {
        reference: v / n,
        parallel_max_rad: angle("options.approach_limit.parallel_max_angle", l.parallel_max_angle)?,
        vacuum_max_rad: angle("options.approach_limit.vacuum_max_angle", l.vacuum_max_angle)?,
    })
}

#[cfg(test)]
mod tests;
