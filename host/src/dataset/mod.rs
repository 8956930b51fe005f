//! Datasets: the project's Ego-Siam format (writer and reader) and loaders of public formats.

pub mod egosiam;

use std::path::PathBuf;

/// A dataset file that cannot be read or used; always names the file and, where it can, the field.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    #[error("{}: {source}", path.display())]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{}: field `{field}`: {message}", path.display())]
    Field { path: PathBuf, field: String, message: String },
    #[error("{}: not valid JSON: {message}", path.display())]
    Json { path: PathBuf, message: String },
    #[error("{}: cannot decode image: {message}", path.display())]
    Image { path: PathBuf, message: String },
}

/// Reads a JSON file into `T`, naming the file and the failing field.
pub fn read_json<T: serde::de::DeserializeOwned>(path: &std::path::Path) -> Result<T, DatasetError> {
    let text = std::fs::read_to_string(path).map_err(|source| DatasetError::Io { path: path.into(), source })?;
    let mut de = serde_json::Deserializer::from_str(&text);
    serde_path_to_error::deserialize(&mut de).map_err(|e| {
        let field = e.path().to_string();
        let inner = e.into_inner();
        if inner.is_syntax() || inner.is_eof() || field == "." {
            DatasetError::Json { path: path.into(), message: inner.to_string() }
        } else {
            DatasetError::Field { path: path.into(), field, message: inner.to_string() }
        }
    })
}
