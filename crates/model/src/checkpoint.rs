//! Checkpoints: a safetensors file of the state dict (f32 or f16, GSNet names and
//! MinkowskiEngine kernel layout `[K³, in, out]`, SPEC §3) plus a JSON manifest beside it
//! (`<name>.manifest.json`) with the configuration, format version and SHA-256 of the weights.
//!
//! Importing a GSNet (graspness_implementation) PyTorch checkpoint: convert it to safetensors
//! with a few lines of Python (torch is needed only there), then call [`import_gsnet`]:
//!
//! ```python
//! import torch
//! from safetensors.torch import save_file
//! sd = torch.load("minkuresunet_realsense.tar", map_location="cpu")["model_state_dict"]
//! save_file({k: v.float().contiguous() for k, v in sd.items() if v.is_floating_point()},
//!           "gsnet.safetensors")
//! ```
//!
//! GSNet's map predictor has 3 rows (objectness ×2, graspness); the vacuum-graspness row and
//! the selector head are not in such a file and are initialised (reported in [`ImportReport`]).

use std::path::{Path, PathBuf};

use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::config::MultiGraspNetConfig;
use crate::error::{ModelError, Result};
use crate::heads::{GRASPABLE_CONV, GRASPABLE_ROWS, SELECTOR_CONV};
use crate::model::MultiGraspNet;
use crate::state::{ParamSource, ParamTensor, StateDict, hex, is_buffer};

/// Version of the checkpoint layout written by this crate.
pub const FORMAT_VERSION: u32 = 1;
/// Model name recorded in manifests.
pub const MODEL_NAME: &str = "MultiGraspNet";
/// Suffix of the manifest file next to a `.safetensors` file.
pub const MANIFEST_SUFFIX: &str = "manifest.json";

/// Storage precision of a checkpoint.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum StorageDtype {
    F32,
    F16,
}

/// The manifest written next to the weights.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    pub format_version: u32,
    pub model: String,
    /// Version of `multigrasp-model` that wrote the file.
    pub crate_version: String,
    pub config: MultiGraspNetConfig,
    pub dtype: StorageDtype,
    /// SHA-256 of the state dict as loaded (f32 values after any f16 rounding), see
    /// [`StateDict::sha256`].
    pub weights_sha256: String,
    /// SHA-256 of the safetensors file bytes.
    pub file_sha256: String,
    pub parameter_count: usize,
    /// Whether the weights come from training (false: random initialisation).
    pub trained: bool,
    /// Free-form origin (training run, imported checkpoint, seed).
    pub source: String,
}

/// Path of the manifest belonging to a weights file.
pub fn manifest_path(weights: &Path) -> PathBuf {
    let mut name = weights.file_stem().map(|s| s.to_os_string()).unwrap_or_default();
    name.push(".");
    name.push(MANIFEST_SUFFIX);
    weights.with_file_name(name)
}

fn io_err(path: &Path, source: std::io::Error) -> ModelError {
    ModelError::Io { path: path.display().to_string(), source }
}

fn st_err(e: safetensors::SafeTensorError) -> ModelError {
    ModelError::Checkpoint(format!("safetensors: {e}"))
}

/// Rounds every value to the storage precision (identity for f32).
pub fn round_to(state: &StateDict, dtype: StorageDtype) -> StateDict {
    match dtype {
        StorageDtype::F32 => state.clone(),
        StorageDtype::F16 => {
            let mut out = StateDict::new();
            for (n, t) in state.iter() {
                let data = t.data.iter().map(|&v| half::f16::from_f32(v).to_f32()).collect();
                out.insert(n.clone(), ParamTensor { shape: t.shape.clone(), data });
            }
            out
        }
    }
}

/// Serialises a state dict to safetensors bytes.
pub fn to_safetensors(state: &StateDict, dtype: StorageDtype) -> Result<Vec<u8>> {
    let buffers: Vec<(String, Vec<usize>, Vec<u8>)> = state
        .iter()
        .map(|(n, t)| {
            let bytes = match dtype {
                StorageDtype::F32 => t.data.iter().flat_map(|v| v.to_le_bytes()).collect(),
                StorageDtype::F16 => t.data.iter().flat_map(|&v| half::f16::from_f32(v).to_le_bytes()).collect(),
            };
            (n.clone(), t.shape.clone(), bytes)
        })
        .collect();
    let st_dtype = match dtype {
        StorageDtype::F32 => Dtype::F32,
        StorageDtype::F16 => Dtype::F16,
    };
    let views = buffers
        .iter()
        .map(|(n, s, b)| Ok((n.as_str(), TensorView::new(st_dtype, s.clone(), b).map_err(st_err)?)))
        .collect::<Result<Vec<_>>>()?;
    safetensors::serialize(views, None).map_err(st_err)
}

/// Reads every floating-point tensor of a safetensors buffer as f32; returns the names of
/// skipped non-float tensors (e.g. PyTorch's `num_batches_tracked`).
pub fn from_safetensors(bytes: &[u8]) -> Result<(StateDict, Vec<String>)> {
    let st = SafeTensors::deserialize(bytes).map_err(st_err)?;
    let mut out = StateDict::new();
    let mut skipped = Vec::new();
    for (name, view) in st.iter() {
        let d = view.data();
        let data: Vec<f32> = match view.dtype() {
            Dtype::F32 => d.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect(),
            Dtype::F16 => d.chunks_exact(2).map(|c| half::f16::from_le_bytes([c[0], c[1]]).to_f32()).collect(),
            Dtype::BF16 => d.chunks_exact(2).map(|c| half::bf16::from_le_bytes([c[0], c[1]]).to_f32()).collect(),
            Dtype::F64 => d.chunks_exact(8).map(|c| f64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]) as f32).collect(),
            _ => {
                skipped.push(name.to_string());
                continue;
            }
        };
        out.insert(name.to_string(), ParamTensor::new(view.shape().to_vec(), data)?);
    }
    Ok((out, skipped))
}

/// Writes `weights` (a `.safetensors` path) and its manifest.
pub fn save(
    weights: &Path,
    state: &StateDict,
    config: &MultiGraspNetConfig,
    dtype: StorageDtype,
    trained: bool,
    source: &str,
) -> Result<Manifest> {
    let bytes = to_safetensors(state, dtype)?;
    let manifest = Manifest {
        format_version: FORMAT_VERSION,
        model: MODEL_NAME.to_string(),
        crate_version: env!("CARGO_PKG_VERSION").to_string(),
        config: config.clone(),
        dtype,
        weights_sha256: round_to(state, dtype).sha256(),
        file_sha256: hex(&Sha256::digest(&bytes)),
        parameter_count: state.num_parameters(),
        trained,
        source: source.to_string(),
    };
    std::fs::write(weights, &bytes).map_err(|e| io_err(weights, e))?;
    let mpath = manifest_path(weights);
    let json = serde_json::to_string_pretty(&manifest).map_err(|e| ModelError::Checkpoint(e.to_string()))?;
    std::fs::write(&mpath, json).map_err(|e| io_err(&mpath, e))?;
    Ok(manifest)
}

/// Loads weights and manifest, verifying the checksums and that the weights fit the config.
pub fn load(weights: &Path) -> Result<(StateDict, Manifest)> {
    let mpath = manifest_path(weights);
    let json = std::fs::read_to_string(&mpath).map_err(|e| io_err(&mpath, e))?;
    let bytes = std::fs::read(weights).map_err(|e| io_err(weights, e))?;
    load_bytes(&bytes, &json, &mpath.display().to_string())
}

/// Loads weights and manifest from memory (a checkpoint embedded in the binary); `label`
/// names it in errors. The same checks as [`load`].
pub fn load_bytes(bytes: &[u8], manifest_json: &str, label: &str) -> Result<(StateDict, Manifest)> {
    let manifest: Manifest = serde_json::from_str(manifest_json).map_err(|e| ModelError::Checkpoint(format!("{label}: {e}")))?;
    if manifest.format_version != FORMAT_VERSION || manifest.model != MODEL_NAME {
        return Err(ModelError::Checkpoint(format!(
            "{label}: model {} format {}, this build reads {MODEL_NAME} format {FORMAT_VERSION}",
            manifest.model, manifest.format_version
        )));
    }
    manifest.config.validate()?;
    let file_sha = hex(&Sha256::digest(bytes));
    if file_sha != manifest.file_sha256 {
        return Err(ModelError::ChecksumMismatch { expected: manifest.file_sha256.clone(), found: file_sha });
    }
    let (state, _) = from_safetensors(bytes)?;
    let found = state.sha256();
    if found != manifest.weights_sha256 {
        return Err(ModelError::ChecksumMismatch { expected: manifest.weights_sha256.clone(), found });
    }
    check_complete(&manifest.config, &state)?;
    Ok((state, manifest))
}

/// Checks that `state` holds exactly the parameters `config` needs, with their shapes.
pub fn check_complete(config: &MultiGraspNetConfig, state: &StateDict) -> Result<()> {
    let reference = MultiGraspNet::from_state(config, state, &burn::tensor::Device::flex())?.state_dict()?;
    if let Some(extra) = state.names().find(|n| reference.get(n).is_none()) {
        return Err(ModelError::Checkpoint(format!("unexpected parameter `{extra}`")));
    }
    Ok(())
}

/// What [`import_gsnet`] did.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ImportReport {
    /// Tensors taken from the file.
    pub imported: usize,
    /// Parameters absent from the file and initialised here.
    pub initialised: Vec<String>,
    /// Tensors in the file this model has no use for.
    pub ignored: Vec<String>,
}

/// Converts a GSNet state dict (as saved by the Python snippet above) to this model's state
/// dict: the backbone, ViewNet, crop and SWAD tensors are used as they are (same names and
/// layout); the map predictor gains its vacuum row and the selector is initialised from `seed`.
pub fn import_gsnet(config: &MultiGraspNetConfig, gsnet: &StateDict, seed: u64) -> Result<(StateDict, ImportReport)> {
    let mut src = gsnet.clone();
    let mut report = ImportReport::default();
    let c = config.backbone.out_channels;
    let init = MultiGraspNet::random(config, seed, &burn::tensor::Device::flex())?.state_dict()?;
    let gw = format!("{GRASPABLE_CONV}.weight");
    let gb = format!("{GRASPABLE_CONV}.bias");
    if let (Some(w), Some(b)) = (src.get(&gw).cloned(), src.get(&gb).cloned()) {
        let gsnet_rows = GRASPABLE_ROWS - 1;
        if w.num_elements() == gsnet_rows * c && b.num_elements() == gsnet_rows {
            let iw = init.fetch(&gw, &[GRASPABLE_ROWS, c, 1])?;
            let ib = init.fetch(&gb, &[GRASPABLE_ROWS])?;
            let mut wd = w.data.clone();
            wd.extend_from_slice(&iw[gsnet_rows * c..]);
            let mut bd = b.data.clone();
            bd.push(ib[gsnet_rows]);
            src.insert(gw.clone(), ParamTensor::new(vec![GRASPABLE_ROWS, c, 1], wd)?);
            src.insert(gb.clone(), ParamTensor::new(vec![GRASPABLE_ROWS], bd)?);
            report.initialised.push(format!("{gw} row {gsnet_rows} (vacuum graspness)"));
        }
    }
    let mut out = StateDict::new();
    for (name, t) in init.iter() {
        match src.remove(name) {
            Some(v) => {
                if !crate::state::shapes_compatible(&v.shape, &t.shape) {
                    return Err(ModelError::ShapeMismatch { name: name.clone(), expected: t.shape.clone(), found: v.shape });
                }
                report.imported += 1;
                out.insert(name.clone(), ParamTensor { shape: t.shape.clone(), data: v.data });
            }
            None => {
                if !name.starts_with(SELECTOR_CONV) && !is_buffer(name) {
                    return Err(ModelError::MissingParameter(name.clone()));
                }
                report.initialised.push(name.clone());
                out.insert(name.clone(), t.clone());
            }
        }
    }
    report.ignored = src.names().map(str::to_string).collect();
    // The result must build the network.
    MultiGraspNet::init(config, &mut ParamSource::state(&out), &burn::tensor::Device::flex())?;
    Ok((out, report))
}
