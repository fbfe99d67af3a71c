//! Safetensors checkpoints of the global MLP policy.
//!
//! Tensors: `layers.{l}.weight` (`[out, in]`, as `torch.nn.Linear`) and `layers.{l}.bias`
//! (`[out]`), all little-endian f32. The `__metadata__` map (string → string) holds:
//! `format` = `tt4-mlp-policy`, `version` = `1`, `obs_space`, `obs_dim`, `action_dim`,
//! `hidden` (e.g. `[128,128,128]`), `activation` = `relu`, `obs_mean`, `obs_std`, `variance`
//! (JSON arrays of f32 written in shortest round-trip form, so loading is bit-exact),
//! `normalisation_fitted` (`true`/`false`), `iteration`, the robot `profile` the policy was
//! trained for and the `certificate` `up` measured (JSON, when known), and the `digest` of all
//! of it ([`super::profile`]), which every load verifies.
//!
//! Writes go to a temporary file in the same directory, which is synced and then renamed over the
//! target, so a reader never sees a half-written checkpoint.

use super::MlpPolicy;
use super::profile::{
    self, CERTIFICATE_KEY, DIGEST_KEY, Integrity, PROFILE_KEY, RobotProfile, Undigested,
};
use crate::obs_space::ObservationSpace;
use safetensors::tensor::{Dtype, SafeTensorError, SafeTensors, TensorView};
use std::collections::HashMap;
use std::io::Write;
use std::path::{Path, PathBuf};

const FORMAT: &str = "tt4-mlp-policy";
const VERSION: &str = "1";
const ACTIVATION: &str = "relu";

/// What the caller expects a checkpoint to contain; any difference is an error.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct CheckpointExpectation {
    /// The observation space; the file's `obs_space` and `obs_dim` must be its name and size.
    pub obs_space: ObservationSpace,
    pub action_dim: usize,
}

/// A checkpoint could not be written or read; every variant names the file.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{}: not a valid safetensors file: {source}", path.display())]
    Format {
        path: PathBuf,
        #[source]
        source: SafeTensorError,
    },
    #[error("{}: `{field}` is missing", path.display())]
    Missing { path: PathBuf, field: String },
    #[error("{}: `{field}` is invalid: {reason}", path.display())]
    Invalid {
        path: PathBuf,
        field: String,
        reason: String,
    },
    #[error(
        "{}: its content does not match its digest (stored {stored}, computed {computed}): \
         the file was damaged or edited after it was written",
        path.display()
    )]
    Digest {
        path: PathBuf,
        stored: String,
        computed: String,
    },
    #[error(
        "{}: has no digest (written before policy files carried one), so its weights cannot be \
         verified; pass --accept-undigested-policy to load it anyway",
        path.display()
    )]
    Undigested { path: PathBuf },
    #[error("{}: `{field}` is {found} in the file but {expected} was expected", path.display())]
    Mismatch {
        path: PathBuf,
        field: String,
        expected: String,
        found: String,
    },
}

impl MlpPolicy {
    /// Writes the policy to `path` atomically (temporary file + rename).
    pub fn save(&self, path: impl AsRef<Path>) -> Result<(), CheckpointError> {
        let path = path.as_ref();
        let io = |source| CheckpointError::Io {
            path: path.to_path_buf(),
            source,
        };
        let bytes = self
            .to_safetensors()
            .map_err(|source| CheckpointError::Format {
                path: path.to_path_buf(),
                source,
            })?;
        let file_name = path.file_name().ok_or_else(|| {
            io(std::io::Error::new(
                std::io::ErrorKind::InvalidInput,
                "path has no file name",
            ))
        })?;
        let mut tmp_name = file_name.to_os_string();
        tmp_name.push(format!(".tmp.{}", std::process::id()));
        let tmp = path.with_file_name(tmp_name);
        let written = (|| {
            let mut file = std::fs::File::create(&tmp)?;
            file.write_all(&bytes)?;
            file.sync_all()?;
            std::fs::rename(&tmp, path)
        })();
        if let Err(e) = written {
            let _ = std::fs::remove_file(&tmp);
            return Err(io(e));
        }
        Ok(())
    }

    /// Reads a checkpoint and checks it against `expected` (observation space and dimensions).
    pub fn load(
        path: impl AsRef<Path>,
        expected: &CheckpointExpectation,
    ) -> Result<Self, CheckpointError> {
        let path = path.as_ref();
        let bytes = std::fs::read(path).map_err(|source| CheckpointError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_bytes(&bytes, path, expected)
    }

    fn to_safetensors(&self) -> Result<Vec<u8>, SafeTensorError> {
        let mut meta = HashMap::new();
        meta.insert("format".into(), FORMAT.into());
        meta.insert("version".into(), VERSION.into());
        meta.insert("obs_space".into(), self.obs_space.name().to_string());
        meta.insert("obs_dim".into(), self.obs_dim.to_string());
        meta.insert("action_dim".into(), self.action_dim.to_string());
        meta.insert(
            "hidden".into(),
            format!("{:?}", self.hidden).replace(' ', ""),
        );
        meta.insert("activation".into(), ACTIVATION.into());
        meta.insert("obs_mean".into(), f32_list(self.obs_mean()));
        meta.insert("obs_std".into(), f32_list(self.obs_std()));
        meta.insert("variance".into(), f32_list(self.variance()));
        meta.insert(
            "normalisation_fitted".into(),
            self.normalisation_fitted.to_string(),
        );
        meta.insert("iteration".into(), self.iteration.to_string());
        if let Some(p) = &self.profile {
            let json = serde_json::to_string(p).expect("a robot profile serialises to JSON");
            meta.insert(PROFILE_KEY.into(), json);
        }
        if let Some(c) = &self.certificate {
            let json = serde_json::to_string(c).expect("a certificate serialises to JSON");
            meta.insert(CERTIFICATE_KEY.into(), json);
        }
        let mut buffers = Vec::with_capacity(2 * self.layers.len());
        for (l, s) in self.layers.iter().enumerate() {
            let w = &self.params[s.weight_offset..s.bias_offset];
            buffers.push((
                format!("layers.{l}.weight"),
                vec![s.outputs, s.inputs],
                le_bytes(w),
            ));
            buffers.push((
                format!("layers.{l}.bias"),
                vec![s.outputs],
                le_bytes(self.bias(l)),
            ));
        }
        let tensors = buffers
            .iter()
            .map(|(n, shape, d)| (n.as_str(), format!("{:?}", Dtype::F32), &shape[..], &d[..]));
        let digest = profile::digest(&meta, tensors);
        meta.insert(DIGEST_KEY.into(), digest);
        let mut views = Vec::with_capacity(buffers.len());
        for (name, shape, data) in &buffers {
            views.push((
                name.clone(),
                TensorView::new(Dtype::F32, shape.clone(), data)?,
            ));
        }
        safetensors::serialize(views, Some(meta)).map(with_sorted_metadata)
    }

    /// Parses a checkpoint already read from `path` (which only names it in errors) and checks
    /// it against `expected` and its digest; a file without a digest is refused. Every weight,
    /// bias and normalisation value must be finite: a NaN policy would otherwise be trained on,
    /// published and driven onto the robot.
    pub fn from_bytes(
        bytes: &[u8],
        path: &Path,
        expected: &CheckpointExpectation,
    ) -> Result<Self, CheckpointError> {
        Self::from_bytes_with(bytes, path, expected, Undigested::Refuse).map(|(p, _)| p)
    }

    /// [`MlpPolicy::from_bytes`], saying what to do with a file that has no digest and whether
    /// it had one.
    pub fn from_bytes_with(
        bytes: &[u8],
        path: &Path,
        expected: &CheckpointExpectation,
        undigested: Undigested,
    ) -> Result<(Self, Integrity), CheckpointError> {
        let p = || path.to_path_buf();
        let format = |source| CheckpointError::Format { path: p(), source };
        let (_, header) = SafeTensors::read_metadata(bytes).map_err(format)?;
        let tensors = SafeTensors::deserialize(bytes).map_err(format)?;
        let empty = HashMap::new();
        let meta = header.metadata().as_ref().unwrap_or(&empty);
        let get = |field: &str| {
            meta.get(field)
                .map(String::as_str)
                .ok_or_else(|| CheckpointError::Missing {
                    path: p(),
                    field: field.into(),
                })
        };
        let check = |field: &str, want: &str| -> Result<(), CheckpointError> {
            let found = get(field)?;
            if found == want {
                return Ok(());
            }
            Err(CheckpointError::Mismatch {
                path: p(),
                field: field.into(),
                expected: format!("`{want}`"),
                found: format!("`{found}`"),
            })
        };
        let invalid = |field: &str, reason: String| CheckpointError::Invalid {
            path: p(),
            field: field.into(),
            reason,
        };
        check("format", FORMAT)?;
        check("version", VERSION)?;
        let integrity = match (meta.get(DIGEST_KEY), undigested) {
            (Some(stored), _) => {
                let all = tensors.tensors();
                let views = all
                    .iter()
                    .map(|(n, v)| (n.as_str(), format!("{:?}", v.dtype()), v.shape(), v.data()));
                let computed = profile::digest(meta, views);
                if *stored != computed {
                    return Err(CheckpointError::Digest {
                        path: p(),
                        stored: stored.clone(),
                        computed,
                    });
                }
                Integrity::Verified
            }
            (None, Undigested::Refuse) => return Err(CheckpointError::Undigested { path: p() }),
            (None, Undigested::Accept) => Integrity::Undigested,
        };
        check("activation", ACTIVATION)?;
        check("obs_space", expected.obs_space.name())?;
        check("obs_dim", &expected.obs_space.dim().to_string())?;
        check("action_dim", &expected.action_dim.to_string())?;
        let hidden = parse_list::<usize>(get("hidden")?)
            .filter(|h| h.iter().all(|&x| x > 0))
            .ok_or_else(|| invalid("hidden", "expected a list of positive integers".into()))?;
        let mut policy =
            MlpPolicy::zeroed(expected.obs_space.clone(), &hidden, expected.action_dim);
        policy.iteration = get("iteration")?
            .parse()
            .map_err(|e| invalid("iteration", format!("{e}")))?;
        let fitted = get("normalisation_fitted")?;
        let fitted = fitted
            .parse()
            .map_err(|e| invalid("normalisation_fitted", format!("{e}")))?;
        policy.set_normalisation_fitted(fitted);
        policy.profile = meta
            .get(PROFILE_KEY)
            .map(|json| serde_json::from_str::<RobotProfile>(json))
            .transpose()
            .map_err(|e| invalid(PROFILE_KEY, e.to_string()))?;
        policy.certificate = meta
            .get(CERTIFICATE_KEY)
            .map(|json| serde_json::from_str(json))
            .transpose()
            .map_err(|e| invalid(CERTIFICATE_KEY, e.to_string()))?;

        let slots = policy.layers.clone();
        for (l, s) in slots.iter().enumerate() {
            let parts = [
                ("weight", vec![s.outputs, s.inputs], s.weight_offset),
                ("bias", vec![s.outputs], s.bias_offset),
            ];
            for (kind, shape, offset) in parts {
                let name = format!("layers.{l}.{kind}");
                let view = tensors
                    .tensor(&name)
                    .map_err(|_| CheckpointError::Missing {
                        path: p(),
                        field: name.clone(),
                    })?;
                if view.dtype() != Dtype::F32 || view.shape() != shape.as_slice() {
                    return Err(CheckpointError::Mismatch {
                        path: p(),
                        field: name,
                        expected: format!("F32 {shape:?}"),
                        found: format!("{} {:?}", view.dtype(), view.shape()),
                    });
                }
                let dst = &mut policy.params[offset..offset + shape.iter().product::<usize>()];
                for (d, chunk) in dst.iter_mut().zip(view.data().chunks_exact(4)) {
                    *d = f32::from_le_bytes(chunk.try_into().expect("chunks of 4 bytes"));
                }
                all_finite(dst).map_err(|reason| invalid(&name, reason))?;
            }
        }
        if tensors.len() != 2 * slots.len() {
            let found = format!("{} tensors", tensors.len());
            let expected = format!("{} tensors", 2 * slots.len());
            let field = "tensors".into();
            return Err(CheckpointError::Mismatch {
                path: p(),
                field,
                expected,
                found,
            });
        }

        let (network_len, obs_dim) = (policy.network_len(), policy.obs_dim);
        let sections = [
            ("obs_mean", network_len, obs_dim),
            ("obs_std", network_len + obs_dim, obs_dim),
            ("variance", network_len + 2 * obs_dim, expected.action_dim),
        ];
        for (field, offset, len) in sections {
            let values = parse_list::<f32>(get(field)?)
                .ok_or_else(|| invalid(field, "expected a list of numbers".into()))?;
            if values.len() != len {
                return Err(CheckpointError::Mismatch {
                    path: p(),
                    field: format!("{field} length"),
                    expected: len.to_string(),
                    found: values.len().to_string(),
                });
            }
            all_finite(&values).map_err(|reason| invalid(field, reason))?;
            policy.params[offset..offset + len].copy_from_slice(&values);
        }
        Ok((policy, integrity))
    }
}

/// `Err` naming the first non-finite value and how many there are.
fn all_finite(values: &[f32]) -> Result<(), String> {
    let Some(first) = values.iter().position(|v| !v.is_finite()) else {
        return Ok(());
    };
    let count = values.iter().filter(|v| !v.is_finite()).count();
    Err(format!(
        "{count} of its {} values are not finite (the first, at flat index {first}, is {})",
        values.len(),
        values[first]
    ))
}

fn le_bytes(values: &[f32]) -> Vec<u8> {
    values.iter().flat_map(|v| v.to_le_bytes()).collect()
}

/// `[a,b,…]` with each f32 in Rust's shortest round-trip form (valid JSON for finite values).
fn f32_list(values: &[f32]) -> String {
    let items: Vec<String> = values.iter().map(|v| format!("{v:?}")).collect();
    format!("[{}]", items.join(","))
}

/// Parses `[a,b,…]`; each item goes through `str::parse`, which rounds correctly once (serde_json
/// would go through f64 first and could round an f32 twice).
fn parse_list<T: std::str::FromStr>(text: &str) -> Option<Vec<T>> {
    let inner = text.trim().strip_prefix('[')?.strip_suffix(']')?.trim();
    if inner.is_empty() {
        return Some(Vec::new());
    }
    inner
        .split(',')
        .map(|item| item.trim().parse().ok())
        .collect()
}

/// Rewrites a serialized file's header with its `__metadata__` entries in key order.
/// `safetensors::serialize` takes the metadata as a `HashMap`, whose iteration order differs
/// from process to process; sorted, the same policy is the same file, byte for byte, so a
/// checkpoint's checksum identifies the policy across runs.
fn with_sorted_metadata(file: Vec<u8>) -> Vec<u8> {
    const N_LEN: usize = 8;
    let header_len = u64::from_le_bytes(file[..N_LEN].try_into().expect("8-byte length")) as usize;
    let header: serde_json::Value = serde_json::from_slice(&file[N_LEN..N_LEN + header_len])
        .expect("safetensors wrote a JSON header");
    let serde_json::Value::Object(mut entries) = header else {
        unreachable!("a safetensors header is a JSON object")
    };
    if let Some(serde_json::Value::Object(meta)) = entries.get_mut("__metadata__") {
        let sorted: std::collections::BTreeMap<String, serde_json::Value> =
            std::mem::take(meta).into_iter().collect();
        meta.extend(sorted);
    }
    let mut new_header = serde_json::to_string(&entries)
        .expect("a JSON object serializes")
        .into_bytes();
    new_header.resize(new_header.len().next_multiple_of(N_LEN), b' ');
    let mut out = Vec::with_capacity(N_LEN + new_header.len() + file.len() - N_LEN - header_len);
    out.extend_from_slice(&(new_header.len() as u64).to_le_bytes());
    out.extend_from_slice(&new_header);
    out.extend_from_slice(&file[N_LEN + header_len..]);
    out
}
