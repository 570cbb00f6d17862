//! The file formats of the layout: numpy's `.npy` arrays and `.npz` archives (streamed, in C
//! order, float64 narrowed to f32), and the numeric variables of MATLAB v5 files.

use std::path::{Path, PathBuf};

use crate::error::{Result, TrainError};

/// The numeric variable `name` of a MATLAB v5 file, widened to f64.
pub(super) fn numeric(path: &Path, mat: &matfile::MatFile, name: &str) -> Result<Vec<f64>> {
    let array = mat.find_by_name(name).ok_or_else(|| TrainError::format(path, format!("no variable `{name}`")))?;
    fn wide<T: Copy>(v: &[T], f: impl Fn(T) -> f64) -> Vec<f64> {
        v.iter().map(|&x| f(x)).collect()
    }
    use matfile::NumericData as N;
    // Integer classes (GraspNet stores `cls_indexes` as integers) widen exactly, except
    // 64-bit values beyond 2^53, which no index or intrinsic reaches.
    Ok(match array.data() {
        N::Double { real, .. } => real.clone(),
        N::Single { real, .. } => wide(real, f64::from),
        N::Int8 { real, .. } => wide(real, f64::from),
        N::UInt8 { real, .. } => wide(real, f64::from),
        N::Int16 { real, .. } => wide(real, f64::from),
        N::UInt16 { real, .. } => wide(real, f64::from),
        N::Int32 { real, .. } => wide(real, f64::from),
        N::UInt32 { real, .. } => wide(real, f64::from),
        N::Int64 { real, .. } => wide(real, |x| x as f64),
        N::UInt64 { real, .. } => wide(real, |x| x as f64),
    })
}

/// A `.npz` archive (numpy's zip of `.npy` members), read member by member.
pub struct NpzArchive {
    path: PathBuf,
    zip: zip::ZipArchive<std::io::BufReader<std::fs::File>>,
}

/// A numeric array of an archive with its shape.
pub(super) type Array<T> = (Vec<u64>, Vec<T>);

impl NpzArchive {
    pub fn open(path: &Path) -> Result<Self> {
        let file = std::fs::File::open(path).map_err(|e| TrainError::io(path, e))?;
        let zip = zip::ZipArchive::new(std::io::BufReader::new(file))
            .map_err(|e| TrainError::format(path, format!("not an .npz archive: {e}")))?;
        Ok(Self { path: path.to_path_buf(), zip })
    }

    pub fn contains(&self, name: &str) -> bool {
        let member = format!("{name}.npy");
        self.zip.file_names().any(|n| n == member)
    }

    fn member(&mut self, name: &str) -> Result<npyz::NpyFile<std::io::BufReader<zip::read::ZipFile<'_>>>> {
        let path = &self.path;
        let member = self.zip.by_name(&format!("{name}.npy")).map_err(|e| TrainError::format(path, format!("array `{name}`: {e}")))?;
        npyz::NpyFile::new(std::io::BufReader::new(member)).map_err(|e| TrainError::io(path, e))
    }

    /// Array `name` as `T` (its dtype must be `T`'s).
    pub fn read<T: npyz::Deserialize>(&mut self, name: &str) -> Result<Array<T>> {
        let path = self.path.clone();
        read_elements(self.member(name)?, &path, name, 1, 0, |v: T| v)
    }

    /// A float array (float32 or float64 in the file) as f32.
    pub fn read_f32(&mut self, name: &str) -> Result<Array<f32>> {
        self.read_f32_strided(name, 1, 0)
    }

    /// Elements `i % stride == phase` of a float array as f32, streamed out of the archive
    /// (a raw label file's `offsets` is ≈ 0.6 GB unpacked; only its widths are kept).
    pub fn read_f32_strided(&mut self, name: &str, stride: usize, phase: usize) -> Result<Array<f32>> {
        let path = self.path.clone();
        read_floats(self.member(name)?, &path, name, stride, phase)
    }
}

/// A float `.npy` file (float32 or float64) as f32.
pub fn read_npy_f32(path: &Path) -> Result<Array<f32>> {
    let file = std::fs::File::open(path).map_err(|e| TrainError::io(path, e))?;
    let npy = npyz::NpyFile::new(std::io::BufReader::new(file)).map_err(|e| TrainError::io(path, e))?;
    read_floats(npy, path, "array", 1, 0)
}

fn read_floats<R: std::io::Read>(npy: npyz::NpyFile<R>, path: &Path, name: &str, stride: usize, phase: usize) -> Result<Array<f32>> {
    let wide = matches!(npy.dtype(), npyz::DType::Plain(t)
        if t.type_char() == npyz::TypeChar::Float && t.num_bytes() == Some(8));
    if wide {
        read_elements(npy, path, name, stride, phase, |v: f64| v as f32)
    } else {
        read_elements(npy, path, name, stride, phase, |v: f32| v)
    }
}

/// Elements `i` of an array with `i % stride == phase`, streamed, in C order.
fn read_elements<R: std::io::Read, T: npyz::Deserialize, U>(
    npy: npyz::NpyFile<R>,
    path: &Path,
    name: &str,
    stride: usize,
    phase: usize,
    convert: impl Fn(T) -> U,
) -> Result<Array<U>> {
    if npy.order() != npyz::Order::C && npy.shape().len() > 1 {
        return Err(TrainError::format(path, format!("`{name}` is in Fortran order")));
    }
    let shape = npy.shape().to_vec();
    let bad = |e: &dyn std::fmt::Display| TrainError::format(path, format!("`{name}`: {e}"));
    let mut out = Vec::with_capacity(usize::try_from(npy.len()).unwrap_or(0) / stride.max(1));
    for (i, v) in npy.data::<T>().map_err(|e| bad(&e))?.enumerate() {
        let v = v.map_err(|e| bad(&e))?;
        if i % stride == phase {
            out.push(convert(v));
        }
    }
    Ok((shape, out))
}

pub(super) fn expect_shape(path: &Path, name: &str, shape: &[u64], want: &[u64]) -> Result<()> {
    if shape != want {
        return Err(TrainError::format(path, format!("`{name}` has shape {shape:?}, expected {want:?}")));
    }
    Ok(())
}
