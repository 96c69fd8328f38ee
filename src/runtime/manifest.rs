//! `models/manifest.json`: where each model came from, its checksum, tensors and licence.
//! Written by `tools/convert_models.py`; checked here before a model is loaded.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use super::RuntimeError;

/// The whole manifest.
#[derive(Clone, Debug, Deserialize, Serialize)]
pub struct Manifest {
    pub models: BTreeMap<String, ModelEntry>,
    #[serde(default)]
    pub licence: serde_json::Value,
}

/// One model file.
#[derive(Clone, Debug, Deserialize, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct ModelEntry {
    pub file: String,
    pub sha256: String,
    pub bytes: u64,
    #[cfg_attr(feature = "openapi", schema(value_type = Object))]
    pub source: serde_json::Value,
    pub inputs: Vec<TensorSpec>,
    pub outputs: Vec<TensorSpec>,
    #[cfg_attr(feature = "openapi", schema(value_type = Object))]
    pub normalisation: serde_json::Value,
    pub licence: String,
}

/// A named tensor; `role` says what MediaPipe's graph uses an output for.
#[derive(Clone, Debug, Deserialize, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct TensorSpec {
    pub name: String,
    pub shape: Vec<Dim>,
    #[serde(default)]
    pub role: Option<String>,
}

/// One dimension of a tensor's shape: a size, or the name of a dynamic one (`"batch"`).
#[derive(Clone, Debug, PartialEq, Eq, Deserialize, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(untagged)]
pub enum Dim {
    Fixed(u64),
    Named(String),
}

impl Dim {
    /// The size, when fixed.
    ///
    /// ```
    /// use posebridge::runtime::manifest::Dim;
    /// let shape: Vec<Dim> = serde_json::from_str(r#"["batch", 3]"#).unwrap();
    /// assert_eq!((shape[0].as_u64(), shape[1].as_u64()), (None, Some(3)));
    /// ```
    pub fn as_u64(&self) -> Option<u64> {
        match self {
            Dim::Fixed(v) => Some(*v),
            Dim::Named(_) => None,
        }
    }
}

/// The lowercase hex SHA-256 of `data`.
///
/// ```
/// assert_eq!(
///     posebridge::runtime::manifest::sha256_hex(b""),
///     "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855"
/// );
/// ```
pub fn sha256_hex(data: &[u8]) -> String {
    hex::encode(Sha256::digest(data))
}

impl Manifest {
    /// Reads `dir/manifest.json`.
    pub fn load(dir: &Path) -> Result<Self, RuntimeError> {
        let path = dir.join("manifest.json");
        let text = std::fs::read_to_string(&path).map_err(|e| RuntimeError::Manifest {
            path: path.clone(),
            message: e.to_string(),
        })?;
        serde_json::from_str(&text).map_err(|e| RuntimeError::Manifest {
            path,
            message: e.to_string(),
        })
    }

    /// The entry for `model`.
    pub fn entry(&self, model: &str) -> Result<&ModelEntry, RuntimeError> {
        self.models
            .get(model)
            .ok_or_else(|| RuntimeError::UnknownModel {
                model: model.to_string(),
            })
    }

    /// Reads the model's file and checks its checksum; the bytes returned are the ones
    /// checked, so nothing can swap the file between check and load.
    pub fn read_verified(
        &self,
        dir: &Path,
        model: &str,
    ) -> Result<(PathBuf, Vec<u8>), RuntimeError> {
        let entry = self.entry(model)?;
        let path = dir.join(&entry.file);
        let bytes = std::fs::read(&path).map_err(|e| RuntimeError::ModelUnreadable {
            model: model.to_string(),
            path: path.clone(),
            message: e.to_string(),
        })?;
        let actual = sha256_hex(&bytes);
        if actual != entry.sha256 {
            return Err(RuntimeError::Checksum {
                model: model.to_string(),
                path,
                expected: entry.sha256.clone(),
                actual,
            });
        }
        Ok((path, bytes))
    }
}

impl ModelEntry {
    /// The output tensor name playing `role`.
    pub fn output(&self, role: &str) -> Option<&str> {
        self.outputs
            .iter()
            .find(|o| o.role.as_deref() == Some(role))
            .map(|o| o.name.as_str())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn manifest_in(dir: &Path, file_bytes: &[u8], sha: &str) -> Manifest {
        std::fs::write(dir.join("m.onnx"), file_bytes).unwrap();
        let json = serde_json::json!({"models": {"m": {
            "file": "m.onnx", "sha256": sha, "bytes": file_bytes.len(), "source": {},
            "inputs": [], "outputs": [{"name": "Identity", "shape": [], "role": "boxes"}],
            "normalisation": {}, "licence": "Apache-2.0"}}});
        std::fs::write(dir.join("manifest.json"), json.to_string()).unwrap();
        Manifest::load(dir).unwrap()
    }

    #[test]
    fn checksum_is_enforced() {
        let dir = std::env::temp_dir().join(format!("pb-manifest-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let m = manifest_in(&dir, b"model", &sha256_hex(b"model"));
        assert_eq!(m.read_verified(&dir, "m").unwrap().1, b"model");
        assert_eq!(m.entry("m").unwrap().output("boxes"), Some("Identity"));
        std::fs::write(dir.join("m.onnx"), b"modeL").unwrap();
        let err = m.read_verified(&dir, "m").unwrap_err();
        assert!(matches!(err, RuntimeError::Checksum { .. }), "{err}");
        assert!(matches!(
            m.entry("other"),
            Err(RuntimeError::UnknownModel { .. })
        ));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
