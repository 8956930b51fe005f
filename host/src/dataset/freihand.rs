//! FreiHAND (Zimmermann et al., ICCV 2019) in its release layout: `training_xyz.json` (per
//! sample 21x3, camera frame, metres, canonical joint order), `training_K.json` (3x3 per
//! sample) and `training/rgb/%08d.jpg`, where image `i` shows sample `i % N` (the release
//! holds up to four background versions of each of its N samples). Right hands.

use std::path::{Path, PathBuf};

use egograsp::skeleton::NUM_JOINTS;

use super::public::{LabelledImage, layout_error};
use super::{DatasetError, read_json};

/// `DIR` itself or `DIR/FreiHAND_pub_v2`, whichever holds `training_xyz.json`.
pub fn data_root(dir: &Path) -> Result<PathBuf, DatasetError> {
    for c in [dir.to_path_buf(), dir.join("FreiHAND_pub_v2")] {
        if c.join("training_xyz.json").is_file() {
            return Ok(c);
        }
    }
    Err(layout_error(dir, "no `training_xyz.json` here or in `FreiHAND_pub_v2/`"))
}

/// Every training image present, with its sample's labels projected through its K.
pub fn read(dir: &Path) -> Result<Vec<LabelledImage>, DatasetError> {
    let root = data_root(dir)?;
    let xyz_path = root.join("training_xyz.json");
    let k_path = root.join("training_K.json");
    let xyz: Vec<Vec<[f64; 3]>> = read_json(&xyz_path)?;
    let ks: Vec<[[f64; 3]; 3]> = read_json(&k_path)?;
    if xyz.len() != ks.len() {
        return Err(DatasetError::Field {
            path: k_path,
            field: ".".into(),
            message: format!("has {} matrices but training_xyz.json has {} samples", ks.len(), xyz.len()),
        });
    }
    let n = xyz.len();
    if n == 0 {
        return Err(DatasetError::Field { path: xyz_path, field: ".".into(), message: "has no sample".into() });
    }
    for (i, s) in xyz.iter().enumerate() {
        if s.len() != NUM_JOINTS {
            return Err(DatasetError::Field {
                path: xyz_path,
                field: format!("[{i}]"),
                message: format!("has {} joints, expected {NUM_JOINTS}", s.len()),
            });
        }
        if let Some(j) = s.iter().position(|p| p.iter().any(|v| !v.is_finite()) || p[2] <= 0.0) {
            return Err(DatasetError::Field {
                path: xyz_path,
                field: format!("[{i}][{j}]"),
                message: format!("{:?} is not a point in front of the camera", s[j]),
            });
        }
    }
    let rgb = root.join("training/rgb");
    if !rgb.is_dir() {
        return Err(layout_error(&root, "no `training/rgb/` folder"));
    }
    let mut out = Vec::new();
    // Version v of sample s is image v * N + s; stop at the first version with no image.
    for version in 0.. {
        let mut any = false;
        for s in 0..n {
            let path = rgb.join(format!("{:08}.jpg", version * n + s));
            if !path.is_file() {
                continue;
            }
            any = true;
            let k = &ks[s];
            let mut l = LabelledImage::unlabelled(path, false);
            // The release re-composites each sample on several backgrounds: one recording.
            l.sequence = format!("sample {s}");
            for (j, p) in xyz[s].iter().enumerate() {
                let mm = p.map(|v| v * 1000.0);
                l.joints_3d_mm[j] = mm.map(|v| v as f32);
                // Pixel-centre convention, like the release's own projectPoints.
                let u = (k[0][0] * mm[0] + k[0][1] * mm[1] + k[0][2] * mm[2]) / mm[2];
                let v = (k[1][0] * mm[0] + k[1][1] * mm[1] + k[1][2] * mm[2]) / mm[2];
                l.joints_2d_px[j] = [u as f32, v as f32];
            }
            l.labelled_2d = [true; NUM_JOINTS];
            l.labelled_3d = [true; NUM_JOINTS];
            out.push(l);
        }
        if !any {
            break;
        }
    }
    if out.is_empty() {
        return Err(layout_error(&rgb, "no `%08d.jpg` image of any training sample"));
    }
    Ok(out)
}
