//! Grasp export in the public evaluators' formats: graspnetAPI's `(N, 17)` float32 grasp
//! array and suctionnetAPI's `(N, 7)` suction array, as NumPy `.npy` files.

use std::io::Write;
use std::path::Path;

use multigrasp_geometry::grasp::{GRASPNET_ROW_LEN, ParallelGrasp, SUCTION_ROW_LEN, VacuumGrasp};
use multigrasp_geometry::io::encode_npy;

/// The grasps as graspnetAPI's `(N, 17)` float32 array.
pub fn graspnet_array(grasps: &[ParallelGrasp]) -> multigrasp_geometry::Result<Vec<u8>> {
    let data: Vec<f32> = grasps.iter().flat_map(|g| g.to_graspnet_row()).collect();
    encode_npy(&[grasps.len() as u64, GRASPNET_ROW_LEN as u64], &data)
}

/// The grasps as suctionnetAPI's `(N, 7)` float32 array.
pub fn suction_array(grasps: &[VacuumGrasp]) -> multigrasp_geometry::Result<Vec<u8>> {
    let data: Vec<f32> = grasps.iter().flat_map(|g| g.to_suction_row()).collect();
    encode_npy(&[grasps.len() as u64, SUCTION_ROW_LEN as u64], &data)
}

pub fn write(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let mut f = std::fs::File::create(path)?;
    f.write_all(bytes)
}

#[cfg(test)]
mod tests {
    use super::*;
    use multigrasp_geometry::io::decode_npy_f32;
    use multigrasp_geometry::nalgebra::{Point3, Vector3};

    #[test]
    fn arrays_have_the_evaluators_shapes_and_rows() {
        let g = ParallelGrasp {
            center: Point3::new(0.1, 0.2, 0.5),
            approach: Vector3::new(0.0, 0.0, 1.0),
            angle: 0.3,
            width: 0.05,
            depth: 0.02,
            score: 0.9,
            object_id: Some(4),
        };
        let (shape, rows) = decode_npy_f32(&graspnet_array(&[g, g]).unwrap()).unwrap();
        assert_eq!(shape, vec![2, GRASPNET_ROW_LEN as u64]);
        assert_eq!(rows[..GRASPNET_ROW_LEN], g.to_graspnet_row());
        let v = VacuumGrasp { contact: Point3::new(0.0, 0.1, 0.4), normal: -Vector3::z(), score: 0.7, object_id: None };
        let (shape, rows) = decode_npy_f32(&suction_array(&[v]).unwrap()).unwrap();
        assert_eq!((shape, rows), (vec![1, SUCTION_ROW_LEN as u64], v.to_suction_row().to_vec()));
    }
}
