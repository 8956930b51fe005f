//! Camera calibration from ArUco targets: the intrinsics file (K.json, OpenCV's model and
//! units), marker poses (IPPE), the cube's pose (voting plus LM) and the solver they share.

pub mod bench;
pub mod cube;
pub mod intrinsics;
pub mod lm;
pub mod overlay;
pub mod pose;
pub mod print;
pub mod rig;
pub mod synthetic;
pub mod target;

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::camera::Intrinsics;

/// K.json: a camera's intrinsics as OpenCV writes them, distortion `[k1, k2, p1, p2, k3]`
/// (a shorter list leaves the rest at zero).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IntrinsicsFile {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    #[serde(default)]
    pub dist: Vec<f64>,
    pub width: u32,
    pub height: u32,
}

/// A calibration file that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum CalibFileError {
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{path}: not a valid intrinsics file: {source}")]
    Json { path: PathBuf, source: serde_json::Error },
    #[error("{path}: field `{field}`: {reason}")]
    Field { path: PathBuf, field: &'static str, reason: String },
}

impl IntrinsicsFile {
    pub fn from_intrinsics(k: &Intrinsics) -> Self {
        IntrinsicsFile {
            fx: k.fx,
            fy: k.fy,
            cx: k.cx,
            cy: k.cy,
            dist: vec![k.k1, k.k2, k.p1, k.p2, k.k3],
            width: k.width,
            height: k.height,
        }
    }

    /// Checks the values (positive finite focal lengths, at most five distortion terms, all
    /// finite) and converts.
    pub fn to_intrinsics(&self, path: &Path) -> Result<Intrinsics, CalibFileError> {
        let bad =
            |field: &'static str, reason: String| CalibFileError::Field { path: path.to_path_buf(), field, reason };
        for (field, v) in [("fx", self.fx), ("fy", self.fy)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(bad(field, format!("{v} is not a positive focal length in pixels")));
            }
        }
        for (field, v) in [("cx", self.cx), ("cy", self.cy)] {
            if !v.is_finite() {
                return Err(bad(field, format!("{v} is not finite")));
            }
        }
        if self.width == 0 || self.height == 0 {
            return Err(bad("width", "width and height must be positive".into()));
        }
        if self.dist.len() > 5 || self.dist.iter().any(|v| !v.is_finite()) {
            return Err(bad(
                "dist",
                format!("{:?}: expected up to five finite values [k1, k2, p1, p2, k3]", self.dist),
            ));
        }
        let d = |i: usize| self.dist.get(i).copied().unwrap_or(0.0);
        Ok(Intrinsics {
            width: self.width,
            height: self.height,
            fx: self.fx,
            fy: self.fy,
            cx: self.cx,
            cy: self.cy,
            k1: d(0),
            k2: d(1),
            p1: d(2),
            p2: d(3),
            k3: d(4),
        })
    }

    /// Reads and checks K.json.
    pub fn read(path: &Path) -> Result<Intrinsics, CalibFileError> {
        let text =
            std::fs::read_to_string(path).map_err(|source| CalibFileError::Io { path: path.to_path_buf(), source })?;
        let file: IntrinsicsFile =
            serde_json::from_str(&text).map_err(|source| CalibFileError::Json { path: path.to_path_buf(), source })?;
        file.to_intrinsics(path)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn intrinsics_file_round_trips_and_names_bad_fields() {
        let mut k = Intrinsics::from_fov(1280, 720, 1.2);
        (k.fx, k.fy) = (900.5, 901.25);
        k.k1 = -0.1;
        k.p2 = 0.001;
        let file = IntrinsicsFile::from_intrinsics(&k);
        let text = serde_json::to_string(&file).unwrap();
        let back: IntrinsicsFile = serde_json::from_str(&text).unwrap();
        assert_eq!(back.to_intrinsics(Path::new("K.json")).unwrap(), k);
        let mut bad = file.clone();
        bad.fy = -3.0;
        let err = bad.to_intrinsics(Path::new("cam/K.json")).unwrap_err().to_string();
        assert!(err.contains("cam/K.json") && err.contains("`fy`"), "{err}");
        bad = file;
        bad.dist = vec![0.0; 6];
        assert!(bad.to_intrinsics(Path::new("K.json")).unwrap_err().to_string().contains("`dist`"));
    }
}
