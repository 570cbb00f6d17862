//! Grasp non-maximum suppression, as graspnetAPI (`GraspGroup.nms`) and suctionnetAPI do:
//! greedy in descending score; a grasp is suppressed by a kept one that is close in
//! translation and (parallel only) in rotation. The planners' post-processing and the
//! evaluator both use it.

use std::collections::HashMap;

use crate::grasp::{ParallelGrasp, VacuumGrasp};
use nalgebra::{Matrix3, Point3};

/// How many grasps NMS keeps: `total`, and at most `per_object` on any one instance
/// (grasps without an instance are not capped; `None`: no cap). Without the cap one large
/// part can take every slot, and a per-instance choice downstream (switching) then finds
/// no grasp on the other parts.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TopK {
    pub total: usize,
    pub per_object: Option<usize>,
}

impl TopK {
    pub fn total(total: usize) -> Self {
        TopK { total, per_object: None }
    }
}

/// Grasps kept so far per instance, against `TopK::per_object`.
struct PerObject {
    cap: Option<usize>,
    kept: HashMap<u32, usize>,
}

impl PerObject {
    fn new(cap: Option<usize>) -> Self {
        PerObject { cap, kept: HashMap::new() }
    }
    fn full(&self, object: Option<u32>) -> bool {
        match (self.cap, object) {
            (Some(cap), Some(id)) => self.kept.get(&id).copied().unwrap_or(0) >= cap,
            _ => false,
        }
    }
    fn keep(&mut self, object: Option<u32>) {
        if let Some(id) = object {
            *self.kept.entry(id).or_insert(0) += 1;
        }
    }
}

/// Angle of the rotation taking `a` to `b`, radians.
pub fn rotation_angle(a: &Matrix3<f32>, b: &Matrix3<f32>) -> f32 {
    let cos = (((a.transpose() * b).trace() - 1.0) * 0.5).clamp(-1.0, 1.0);
    cos.acos()
}

/// Indices of `scores` in descending score order (NaN last), stable for ties.
fn by_score_desc(scores: impl Iterator<Item = f32>) -> Vec<usize> {
    let scores: Vec<f32> = scores.collect();
    let mut order: Vec<usize> = (0..scores.len()).collect();
    order.sort_by(|&i, &j| scores[j].total_cmp(&scores[i]));
    order
}

/// Keeps at most `limit` parallel grasps; a candidate within `translation_m` and
/// `rotation_rad` of a kept grasp is suppressed. Output is best first.
pub fn nms_parallel(grasps: &[ParallelGrasp], translation_m: f32, rotation_rad: f32, limit: TopK) -> Vec<ParallelGrasp> {
    nms_parallel_accepting(grasps, translation_m, rotation_rad, limit, |_| true)
}

/// `nms_parallel` over the grasps `accept` passes, asking `accept` only about grasps that
/// survive suppression (the same result as filtering first, with fewer calls).
pub fn nms_parallel_accepting(
    grasps: &[ParallelGrasp],
    translation_m: f32,
    rotation_rad: f32,
    limit: TopK,
    accept: impl FnMut(&ParallelGrasp) -> bool,
) -> Vec<ParallelGrasp> {
    let t2 = translation_m * translation_m;
    let key = |g: &ParallelGrasp| (g.center, *g.rotation().matrix());
    let close = |(kc, kr): &(Point3<f32>, Matrix3<f32>), (c, r): &(Point3<f32>, Matrix3<f32>)| {
        (kc - c).norm_squared() < t2 && rotation_angle(kr, r) < rotation_rad
    };
    greedy(grasps, limit, key, close, accept)
}

/// Keeps at most `limit` vacuum grasps at least `translation_m` apart, best first.
pub fn nms_vacuum(grasps: &[VacuumGrasp], translation_m: f32, limit: TopK) -> Vec<VacuumGrasp> {
    nms_vacuum_accepting(grasps, translation_m, limit, |_| true)
}

/// `nms_vacuum` over the grasps `accept` passes, asking `accept` only about grasps that
/// survive suppression (the same result as filtering first, with fewer calls: for a costly
/// test such as the cup fit).
pub fn nms_vacuum_accepting(
    grasps: &[VacuumGrasp],
    translation_m: f32,
    limit: TopK,
    accept: impl FnMut(&VacuumGrasp) -> bool,
) -> Vec<VacuumGrasp> {
    let t2 = translation_m * translation_m;
    greedy(grasps, limit, |g: &VacuumGrasp| g.contact, |k, c| (k - c).norm_squared() < t2, accept)
}

/// A grasp NMS ranks: its score and the instance it is capped on.
trait Ranked: Copy {
    fn score(&self) -> f32;
    fn object_id(&self) -> Option<u32>;
}

impl Ranked for ParallelGrasp {
    fn score(&self) -> f32 {
        self.score
    }
    fn object_id(&self) -> Option<u32> {
        self.object_id
    }
}

impl Ranked for VacuumGrasp {
    fn score(&self) -> f32 {
        self.score
    }
    fn object_id(&self) -> Option<u32> {
        self.object_id
    }
}

/// Greedy suppression in descending score: a candidate is dropped when `close(kept, its)`
/// holds for the `key` of a kept grasp (keys computed once per candidate), or when its
/// instance is full; `accept` is asked only about the survivors.
fn greedy<G: Ranked, K>(
    grasps: &[G],
    limit: TopK,
    key: impl Fn(&G) -> K,
    close: impl Fn(&K, &K) -> bool,
    mut accept: impl FnMut(&G) -> bool,
) -> Vec<G> {
    let mut kept: Vec<(G, K)> = Vec::new();
    let mut per_object = PerObject::new(limit.per_object);
    for i in by_score_desc(grasps.iter().map(Ranked::score)) {
        if kept.len() >= limit.total {
            break;
        }
        let g = grasps[i];
        if per_object.full(g.object_id()) {
            continue;
        }
        let k = key(&g);
        if !kept.iter().any(|(_, kk)| close(kk, &k)) && accept(&g) {
            per_object.keep(g.object_id());
            kept.push((g, k));
        }
    }
    kept.into_iter().map(|(g, _)| g).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Point3, Vector3};

    fn pg(x: f32, angle: f32, score: f32) -> ParallelGrasp {
        ParallelGrasp {
            center: Point3::new(x, 0.0, 0.5),
            approach: Vector3::new(0.0, 0.0, 1.0),
            angle,
            width: 0.05,
            depth: 0.02,
            score,
            object_id: None,
        }
    }

    #[test]
    fn rotation_angle_of_hand_computed_rotations() {
        let a = *pg(0.0, 0.0, 1.0).rotation().matrix();
        let b = *pg(0.0, 0.5, 1.0).rotation().matrix();
        assert!((rotation_angle(&a, &b) - 0.5).abs() < 1e-4);
        assert!(rotation_angle(&a, &a) < 1e-3);
    }

    #[test]
    fn close_and_similar_grasps_are_suppressed_by_the_better_one() {
        let grasps = [
            pg(0.0, 0.0, 0.5),
            pg(0.01, 0.1, 0.9), // near the first, similar rotation, better
            pg(0.01, 1.2, 0.4), // near but rotated by > 30°: kept
            pg(0.1, 0.0, 0.3),  // far: kept
        ];
        let kept = nms_parallel(&grasps, 0.03, 30f32.to_radians(), TopK::total(10));
        let scores: Vec<f32> = kept.iter().map(|g| g.score).collect();
        assert_eq!(scores, vec![0.9, 0.4, 0.3]);
    }

    #[test]
    fn limit_caps_the_output() {
        let grasps: Vec<_> = (0..10).map(|i| pg(i as f32 * 0.1, 0.0, i as f32)).collect();
        let kept = nms_parallel(&grasps, 0.03, 0.5, TopK::total(3));
        assert_eq!(kept.iter().map(|g| g.score).collect::<Vec<_>>(), vec![9.0, 8.0, 7.0]);
    }

    #[test]
    fn vacuum_nms_by_distance() {
        let v = |x: f32, s: f32| VacuumGrasp { contact: Point3::new(x, 0.0, 0.5), normal: -Vector3::z(), score: s, object_id: None };
        let kept = nms_vacuum(&[v(0.0, 0.2), v(0.015, 0.8), v(0.03, 0.5)], 0.02, TopK::total(10));
        // 0.015 (0.8) suppresses both 0.0 and 0.03 (within 2 cm).
        assert_eq!(kept.len(), 1);
        assert_eq!(kept[0].score, 0.8);
        let kept = nms_vacuum(&[v(0.0, 0.2), v(0.025, 0.8)], 0.02, TopK::total(10));
        assert_eq!(kept.len(), 2);
    }

    #[test]
    fn accepting_nms_equals_filtering_first_and_asks_only_about_survivors() {
        // 40 grasps on a line 7 mm apart with pseudo-random scores on four objects (and some
        // on none); every third is refused.
        let grasps: Vec<VacuumGrasp> = (0..40)
            .map(|i| VacuumGrasp {
                contact: Point3::new(i as f32 * 0.007, 0.0, 0.5),
                normal: -Vector3::z(),
                score: ((i * 37) % 41) as f32,
                object_id: (i % 5 != 4).then_some((i % 5) as u32),
            })
            .collect();
        let refused = |g: &VacuumGrasp| (g.score as i32) % 3 == 0;
        for total in [1, 3, 5, 40] {
            for per_object in [None, Some(1), Some(2)] {
                let limit = TopK { total, per_object };
                let filtered: Vec<VacuumGrasp> = grasps.iter().copied().filter(|g| !refused(g)).collect();
                let mut asked = 0;
                let lazy = nms_vacuum_accepting(&grasps, 0.02, limit, |g| {
                    asked += 1;
                    !refused(g)
                });
                assert_eq!(lazy, nms_vacuum(&filtered, 0.02, limit), "{limit:?}");
                assert!(asked < grasps.len(), "{limit:?}: asked about {asked}");
            }
        }
    }

    #[test]
    fn per_object_cap_leaves_room_for_the_other_objects() {
        // Object 0 has the five best grasps, far apart; objects 1 and 2 one each.
        let mut grasps: Vec<ParallelGrasp> =
            (0..5).map(|i| ParallelGrasp { object_id: Some(0), ..pg(i as f32 * 0.1, 0.0, 10.0 - i as f32) }).collect();
        grasps.push(ParallelGrasp { object_id: Some(1), ..pg(1.0, 0.0, 2.0) });
        grasps.push(ParallelGrasp { object_id: Some(2), ..pg(2.0, 0.0, 1.0) });
        grasps.push(ParallelGrasp { object_id: None, ..pg(3.0, 0.0, 0.5) });
        let ids = |k: &[ParallelGrasp]| k.iter().map(|g| g.object_id).collect::<Vec<_>>();
        let uncapped = nms_parallel(&grasps, 0.03, 0.5, TopK::total(4));
        assert_eq!(ids(&uncapped), vec![Some(0); 4]);
        let capped = nms_parallel(&grasps, 0.03, 0.5, TopK { total: 4, per_object: Some(2) });
        assert_eq!(ids(&capped), vec![Some(0), Some(0), Some(1), Some(2)]);
        // The best grasps of the capped object are the ones kept; unassigned grasps are not capped.
        assert_eq!(capped[1].score, 9.0);
        let all = nms_parallel(&grasps, 0.03, 0.5, TopK { total: 10, per_object: Some(1) });
        assert_eq!(ids(&all), vec![Some(0), Some(1), Some(2), None]);
    }
}
