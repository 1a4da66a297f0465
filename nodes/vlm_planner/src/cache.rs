//! Recorded answers: every request/response pair stored under the SHA-256 of the request
//! body (`<dir>/<hash>.json`), so `replay` serves exactly what a VLM answered before, and
//! fails loudly on a request it has not seen. Request bodies never hold the API key.

use std::path::{Path, PathBuf};

use serde_json::{json, Value};
use sha2::{Digest, Sha256};

#[derive(Debug, thiserror::Error)]
pub enum CacheError {
    #[error("replay: no recorded answer for request {hash} in {dir} (record it first: mode vlm with cache.record true, or `tdp plan --mode vlm`)")]
    Miss { hash: String, dir: PathBuf },
    #[error("{path}: {message}")]
    Io { path: PathBuf, message: String },
}

/// The content hash of a request body (hex SHA-256 of its JSON bytes).
pub fn request_hash(body: &Value) -> String {
    let bytes = serde_json::to_vec(body).expect("a JSON value serialises");
    let digest = Sha256::digest(&bytes);
    digest.iter().map(|b| format!("{b:02x}")).collect()
}

#[derive(Debug, Clone)]
pub struct Cache {
    dir: PathBuf,
}

impl Cache {
    pub fn new(dir: impl Into<PathBuf>) -> Self {
        Self { dir: dir.into() }
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    fn path(&self, hash: &str) -> PathBuf {
        self.dir.join(format!("{hash}.json"))
    }

    /// Stores a pair (atomically: a crash leaves no half-written entry).
    pub fn store(&self, request: &Value, response: &Value) -> Result<String, CacheError> {
        let hash = request_hash(request);
        let io = |path: &Path, e: std::io::Error| CacheError::Io {
            path: path.into(),
            message: e.to_string(),
        };
        std::fs::create_dir_all(&self.dir).map_err(|e| io(&self.dir, e))?;
        let path = self.path(&hash);
        let tmp = path.with_extension("json.partial");
        let text = serde_json::to_string_pretty(&json!({"request": request, "response": response}))
            .expect("a JSON value serialises");
        std::fs::write(&tmp, text).map_err(|e| io(&tmp, e))?;
        std::fs::rename(&tmp, &path).map_err(|e| io(&path, e))?;
        Ok(hash)
    }

    /// The recorded response to `request`.
    pub fn load(&self, request: &Value) -> Result<Value, CacheError> {
        let hash = request_hash(request);
        let path = self.path(&hash);
        let text = match std::fs::read_to_string(&path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                return Err(CacheError::Miss {
                    hash,
                    dir: self.dir.clone(),
                })
            }
            Err(e) => {
                return Err(CacheError::Io {
                    path,
                    message: e.to_string(),
                })
            }
        };
        let mut entry: Value = serde_json::from_str(&text).map_err(|e| CacheError::Io {
            path: path.clone(),
            message: format!("not a cache entry: {e}"),
        })?;
        match entry.get_mut("response").map(Value::take) {
            Some(r) if !r.is_null() => Ok(r),
            _ => Err(CacheError::Io {
                path,
                message: "cache entry has no \"response\"".into(),
            }),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pairs_round_trip_and_misses_are_loud() {
        let dir = tempfile::tempdir().unwrap();
        let cache = Cache::new(dir.path().join("c"));
        let req = json!({"model": "m", "messages": ["x"]});
        let miss = cache.load(&req).unwrap_err().to_string();
        assert!(miss.contains("no recorded answer"), "{miss}");
        let hash = cache.store(&req, &json!({"choices": []})).unwrap();
        assert_eq!(hash.len(), 64);
        assert_eq!(cache.load(&req).unwrap(), json!({"choices": []}));
        assert!(cache.load(&json!({"model": "other"})).is_err());
    }
}
