//! EgoDexter (Mueller et al., ICCV 2017) in its release layout: `data/<sequence>/color/*.png`
//! (640x480, sorted by name) and `data/<sequence>/annotation.txt_3D.txt`, one line per colour
//! image with the five fingertips (thumb, index, middle, ring, little) as `x, y, z;` in the
//! depth camera's frame (mm), `0, 0, 0` where a tip is not annotated. Only fingertips are
//! labelled; their colour-image positions come from the release's depth-to-colour extrinsics
//! and colour intrinsics. Left hands.

use std::path::{Path, PathBuf};

use egograsp::skeleton::FINGERTIPS;

use super::DatasetError;
use super::public::{LabelledImage, layout_error, parse_numbers, read_text, sorted_entries};

/// Colour camera intrinsics (fx, fy, cx, cy), pixels.
pub const COLOUR_INTRINSICS: [f64; 4] = [617.173, 617.173, 315.453, 242.259];
/// Depth-to-colour extrinsics [R | t], t in mm: `colour = R * depth + t`.
pub const COLOUR_FROM_DEPTH: [[f64; 4]; 3] =
    [[1.0000, 0.00090442, -0.0074, 20.2365], [-0.00071933, 0.9997, 0.0248, 1.2846], [0.0075, -0.0248, 0.9997, 5.7360]];
pub const ANNOTATION_3D: &str = "annotation.txt_3D.txt";
const TIP_NAMES: [&str; 5] = ["thumb", "index", "middle", "ring", "little"];

/// The folder of sequences: `dir`, `dir/data` or `dir/EgoDexter/data`.
pub fn data_root(dir: &Path) -> Result<PathBuf, DatasetError> {
    for c in [dir.to_path_buf(), dir.join("data"), dir.join("EgoDexter/data")] {
        if sequences(&c).is_ok_and(|s| !s.is_empty()) {
            return Ok(c);
        }
    }
    Err(layout_error(
        dir,
        format!("no sequence folder (with `color/` and `{ANNOTATION_3D}`) here, in `data/` or in `EgoDexter/data/`"),
    ))
}

fn sequences(root: &Path) -> Result<Vec<PathBuf>, DatasetError> {
    Ok(sorted_entries(root)?
        .into_iter()
        .filter(|p| p.join("color").is_dir() && p.join(ANNOTATION_3D).is_file())
        .collect())
}

/// A depth-frame point (mm) in the colour camera's frame.
pub fn colour_from_depth(p: [f64; 3]) -> [f64; 3] {
    let m = &COLOUR_FROM_DEPTH;
    std::array::from_fn(|r| m[r][0] * p[0] + m[r][1] * p[1] + m[r][2] * p[2] + m[r][3])
}

/// Projects a colour-frame point (mm) to colour pixels.
pub fn project_colour(p: [f64; 3]) -> [f64; 2] {
    let [fx, fy, cx, cy] = COLOUR_INTRINSICS;
    [fx * p[0] / p[2] + cx, fy * p[1] / p[2] + cy]
}

/// Every colour image of every sequence, with its annotated fingertips.
pub fn read(dir: &Path) -> Result<Vec<LabelledImage>, DatasetError> {
    let root = data_root(dir)?;
    let mut out = Vec::new();
    for seq in sequences(&root)? {
        let images: Vec<PathBuf> = sorted_entries(&seq.join("color"))?
            .into_iter()
            .filter(|p| p.extension().is_some_and(|e| e.eq_ignore_ascii_case("png")))
            .collect();
        let ann_path = seq.join(ANNOTATION_3D);
        let text = read_text(&ann_path)?;
        let lines: Vec<&str> = text.lines().collect();
        let n_lines = lines.iter().rposition(|l| !l.trim().is_empty()).map_or(0, |i| i + 1);
        if n_lines != images.len() {
            return Err(DatasetError::Field {
                path: ann_path,
                field: "lines".into(),
                message: format!("has {n_lines} annotation lines for {} images in color/", images.len()),
            });
        }
        for (i, (image, line)) in images.into_iter().zip(&lines).enumerate() {
            let v = parse_numbers(&ann_path, i + 1, line, 15, |k| {
                format!("{} tip {}", TIP_NAMES[k / 3], ["x", "y", "z"][k % 3])
            })?;
            let mut l = LabelledImage::unlabelled(image, true);
            l.with_object = Some(true);
            l.sequence = seq.file_name().map(|n| n.to_string_lossy().to_string()).unwrap_or_default();
            for (t, &joint) in FINGERTIPS.iter().enumerate() {
                let d = [v[3 * t] as f64, v[3 * t + 1] as f64, v[3 * t + 2] as f64];
                if d.iter().all(|c| c.abs() < 1e-6) {
                    continue;
                }
                if d[2] <= 0.0 {
                    return Err(DatasetError::Field {
                        path: ann_path,
                        field: format!("line {}, {} tip z", i + 1, TIP_NAMES[t]),
                        message: format!("{} is not in front of the camera", d[2]),
                    });
                }
                let c = colour_from_depth(d);
                let px = project_colour(c);
                l.joints_3d_mm[joint] = c.map(|x| x as f32);
                l.joints_2d_px[joint] = px.map(|x| x as f32);
                l.labelled_2d[joint] = true;
                l.labelled_3d[joint] = true;
            }
            out.push(l);
        }
    }
    if out.is_empty() {
        return Err(layout_error(&root, "no colour image in any sequence"));
    }
    Ok(out)
}
