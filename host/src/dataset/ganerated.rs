//! GANerated Hands (Mueller et al., CVPR 2018) in its release layout:
//! `data/{noObject,withObject}/NNNN/MMMM_color_composed.png` with `MMMM_joint2D.txt` (42
//! comma-separated values, 256x256 image pixels) and `MMMM_joint_pos_global.txt` (63 values,
//! camera frame, mm) beside each image. The joint order is the canonical one and the hands
//! are left hands (see docs/datasets.md for the sources).

use std::path::{Path, PathBuf};

use egograsp::skeleton::NUM_JOINTS;

use super::DatasetError;
use super::public::{LabelledImage, layout_error, parse_numbers, read_text, sorted_entries, value_name};

pub const SUBSETS: [&str; 2] = ["noObject", "withObject"];
const IMAGE_SUFFIX: &str = "_color_composed.png";

/// The folder holding `noObject/` and `withObject/`: `dir` itself, `dir/data` or
/// `dir/GANeratedHands_Release/data`.
pub fn data_root(dir: &Path) -> Result<PathBuf, DatasetError> {
    for c in [dir.to_path_buf(), dir.join("data"), dir.join("GANeratedHands_Release/data")] {
        if SUBSETS.iter().any(|s| c.join(s).is_dir()) {
            return Ok(c);
        }
    }
    Err(layout_error(
        dir,
        "no `noObject/` or `withObject/` folder here, in `data/` or in `GANeratedHands_Release/data/`",
    ))
}

/// Every image of the subsets named (both when `subsets` is empty), with its labels.
pub fn read(dir: &Path, subsets: &[&str]) -> Result<Vec<LabelledImage>, DatasetError> {
    let root = data_root(dir)?;
    let mut out = Vec::new();
    for subset in SUBSETS {
        if !subsets.is_empty() && !subsets.contains(&subset) {
            continue;
        }
        let sub = root.join(subset);
        if !sub.is_dir() {
            continue;
        }
        for seq in sorted_entries(&sub)? {
            if !seq.is_dir() {
                continue;
            }
            for file in sorted_entries(&seq)? {
                let Some(stem) = file.file_name().and_then(|n| n.to_str()).and_then(|n| n.strip_suffix(IMAGE_SUFFIX))
                else {
                    continue;
                };
                out.push(read_one(&seq, stem, &file, subset == "withObject")?);
            }
        }
    }
    if out.is_empty() {
        return Err(layout_error(&root, format!("no `*{IMAGE_SUFFIX}` image in its subset folders")));
    }
    Ok(out)
}

fn read_one(seq: &Path, stem: &str, image: &Path, with_object: bool) -> Result<LabelledImage, DatasetError> {
    let p2 = seq.join(format!("{stem}_joint2D.txt"));
    let p3 = seq.join(format!("{stem}_joint_pos_global.txt"));
    let v2 = parse_numbers(&p2, 1, &read_text(&p2)?, 2 * NUM_JOINTS, |i| value_name(i, 2))?;
    let v3 = parse_numbers(&p3, 1, &read_text(&p3)?, 3 * NUM_JOINTS, |i| value_name(i, 3))?;
    let mut l = LabelledImage::unlabelled(image.to_path_buf(), true);
    for j in 0..NUM_JOINTS {
        l.joints_2d_px[j] = [v2[2 * j], v2[2 * j + 1]];
        l.joints_3d_mm[j] = [v3[3 * j], v3[3 * j + 1], v3[3 * j + 2]];
    }
    l.labelled_2d = [true; NUM_JOINTS];
    l.labelled_3d = [true; NUM_JOINTS];
    l.with_object = Some(with_object);
    let seq_name = seq.file_name().map(|n| n.to_string_lossy().to_string()).unwrap_or_default();
    l.sequence = format!("{}/{seq_name}", if with_object { "withObject" } else { "noObject" });
    Ok(l)
}
