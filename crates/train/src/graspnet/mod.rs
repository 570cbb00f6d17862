//! A reader for the real GraspNet-1Billion layout, so a user with that dataset trains the
//! same network, refiner included:
//!
//! ```text
//! <root>/scenes/scene_XXXX/<camera>/depth/VVVV.png     uint16 depth, `factor_depth` units/m
//! <root>/scenes/scene_XXXX/<camera>/label/VVVV.png     uint8 object index + 1, 0 background
//! <root>/scenes/scene_XXXX/<camera>/meta/VVVV.mat      MATLAB v5: intrinsic_matrix, factor_depth,
//!                                                      cls_indexes [1, K], poses [3, 4, K]
//! <root>/scenes/scene_XXXX/<camera>/camera_poses.npy   [256, 4, 4] and cam0_wrt_table.npy [4, 4]
//!                                                      (optional: the workspace box)
//! <root>/graspness/scene_XXXX/<camera>/VVVV.npy        float [N] or [N, 1] point graspness (optional)
//! <root>/grasp_label/OOO_labels.npz                    points [P, 3], scores [P, V, A, D] (μ),
//!                                                      offsets [P, V, A, D, 3] (angle, depth, width)
//!                                                      or width [P, V, A, D] (GSNet's simplified
//!                                                      labels; also read from grasp_label_simplified/),
//!                                                      collision [P, V, A, D] bool (optional: with
//!                                                      the object itself)
//! <root>/collision_label/scene_XXXX/collision_labels.npz   arr_k [P, V, A, D] bool, k-th object of
//!                                                      cls_indexes, true where the grasp collides
//! ```
//!
//! With the camera poses, a frame keeps only the points inside the objects' box in the table
//! frame grown by 2 cm (GSNet's workspace mask); without them, every valid-depth pixel. The
//! graspness file (GSNet's `generate_graspness.py`) holds one value per valid-depth pixel in
//! row-major order, or one per pixel inside the workspace box (its `remove_outlier`). It is
//! optional: without it each object point takes the graspness of its object's nearest label
//! point (the fraction of that point's grasps force-closed at μ ≤ 0.8 and free of collision,
//! GSNet's rule and the simulated dataset's), min-max normalised over the frame's object
//! points. GraspNet's object `OOO` is `cls_index − 1`
//! (the label image's value − 1). The labels' views, angles and depths are GSNet's, the
//! project's own: template views on the Fibonacci sphere, 12 in-plane angles over π,
//! depths 0.01–0.04 m; a grasp's friction coefficient is rounded up to the next of the
//! project's μ levels (0.2, 0.4, …, 1.2: a grasp force-closed at μ = 0.3 is one at 0.4), and
//! grasps wider than the model's `max_width_m` are dropped, as GSNet's label mask does.
//! GraspNet has no vacuum labels, so runs on this layout use `task = "parallel"`.

//!
//! The module is split by concern: `format` reads the files (numpy's `.npy` / `.npz`, the
//! numeric variables of MATLAB v5 files), `layout` the dataset's directory layout (a frame's
//! meta, depth and label images, camera poses, the workspace box), and `samples` the grasp
//! and collision labels and the training samples built from them.

mod format;
mod layout;
mod samples;

pub use format::{NpzArchive, read_npy_f32};
pub use layout::{GraspNetFrame, GraspNetLayout, GraspNetMeta, GraspNetObject, WORKSPACE_MARGIN_M, read_meta};
pub use samples::{GraspNetTrainingSet, POINT_GRASPNESS_MU, mu_level, read_collision_labels, read_object_labels};
