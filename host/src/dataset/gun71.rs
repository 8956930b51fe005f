//! GUN-71, the Grasp UNderstanding dataset (Rogez et al., ICCV 2015): RGB `.jpg` images under
//! `SubjectN/...` whose file name starts with the grasp class, a letter then two digits
//! (`G05...` is class 5, 1..=73 with 51 and 62 unused: 71 classes). Classes 1..=33 are Feix's
//! 33 types in Feix's numbering; the others depend on the object rather than on the hand
//! (the paper evaluates on the 33 and on Cutkosky's 17), and are kept with no Feix label.
//! The release labels no joint (right hands). A `*_gt.json` beside an image (`NAME_rgb.jpg`
//! with `NAME_gt.json`, as the realistic validation set writes them) adds its 2-D and 3-D
//! joints and side, so that evaluation can tell the keypoints' share of a grasp error from
//! the hand search's and the classifier's.

use std::path::{Path, PathBuf};

use egograsp::skeleton::{JOINT_NAMES, NUM_JOINTS};
use egograsp::taxonomy::Feix;
use serde::Deserialize;

use super::DatasetError;
use super::public::{LabelledImage, layout_error, sorted_entries};

pub const MAX_CLASS: u8 = 73;
pub const UNUSED_CLASSES: [u8; 2] = [51, 62];
const MAX_DEPTH: usize = 4;

/// The grasp class a GUN-71 file name starts with.
pub fn class_of(path: &Path) -> Result<u8, DatasetError> {
    let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("");
    let b = name.as_bytes();
    let bad = |m: String| DatasetError::Field { path: path.into(), field: "file name".into(), message: m };
    if b.len() < 3 || !b[0].is_ascii_alphabetic() || !b[1].is_ascii_digit() || !b[2].is_ascii_digit() {
        return Err(bad(format!("`{name}` does not start with a grasp class (a letter and two digits, e.g. G05)")));
    }
    let class = (b[1] - b'0') * 10 + (b[2] - b'0');
    if class == 0 || class > MAX_CLASS || UNUSED_CLASSES.contains(&class) {
        return Err(bad(format!("class {class} is not a GUN-71 class (1..={MAX_CLASS} without 51 and 62)")));
    }
    Ok(class)
}

fn walk(dir: &Path, depth: usize, out: &mut Vec<PathBuf>) -> Result<(), DatasetError> {
    for p in sorted_entries(dir)? {
        if p.is_dir() {
            if depth < MAX_DEPTH {
                walk(&p, depth + 1, out)?;
            }
        } else if p.extension().is_some_and(|e| e.eq_ignore_ascii_case("jpg")) {
            out.push(p);
        }
    }
    Ok(())
}

/// Every RGB image with its class: (image, GUN-71 class).
pub fn read(dir: &Path) -> Result<Vec<(LabelledImage, u8)>, DatasetError> {
    let mut files = Vec::new();
    walk(dir, 0, &mut files)?;
    if files.is_empty() {
        return Err(layout_error(dir, format!("no `.jpg` image within {MAX_DEPTH} folder levels")));
    }
    files
        .into_iter()
        .map(|f| {
            let class = class_of(&f)?;
            let gt = gt_path(&f);
            let mut l = LabelledImage::unlabelled(f, false);
            l.with_object = Some(true);
            l.feix = if class <= 33 { Feix::new(class).ok() } else { None };
            if gt.is_file() {
                apply_labels(&gt, &mut l)?;
            }
            Ok((l, class))
        })
        .collect()
}

/// The label file beside an image: `NAME_rgb.jpg` (or `NAME.jpg`) has `NAME_gt.json`.
pub fn gt_path(image: &Path) -> PathBuf {
    let name = image.file_name().and_then(|n| n.to_str()).unwrap_or("");
    let stem = name.rsplit_once('.').map_or(name, |s| s.0);
    image.with_file_name(format!("{}_gt.json", stem.strip_suffix("_rgb").unwrap_or(stem)))
}

/// The fields of a `_gt.json` this loader reads; others (the object, the scene) are ignored.
#[derive(Deserialize)]
struct GtFile {
    handedness: String,
    joint_names: Option<Vec<String>>,
    joints_2d: Vec<[f32; 2]>,
    joints_3d_cam_mm: Option<Vec<[f32; 3]>>,
    /// Per joint, 1 where it projects inside the image; all labelled when absent.
    in_image: Option<Vec<u8>>,
}

fn apply_labels(gt: &Path, l: &mut LabelledImage) -> Result<(), DatasetError> {
    let g: GtFile = super::read_json(gt)?;
    let bad = |field: &str, message: String| DatasetError::Field { path: gt.into(), field: field.into(), message };
    // MediaPipe's and many datasets' name for the little finger is `pinky`.
    let canonical = |n: &str| n.strip_prefix("pinky").map_or(n.to_string(), |rest| format!("little{rest}"));
    if let Some(names) = &g.joint_names
        && names.iter().map(|n| canonical(n)).ne(JOINT_NAMES.iter().map(|n| n.to_string()))
    {
        return Err(bad("joint_names", format!("not the 21 canonical joints in order ({})", JOINT_NAMES.join(", "))));
    }
    l.left_hand = match g.handedness.as_str() {
        "left" => true,
        "right" => false,
        other => return Err(bad("handedness", format!("`{other}` is not left or right"))),
    };
    let count = |field: &str, n: usize| {
        if n == NUM_JOINTS { Ok(()) } else { Err(bad(field, format!("{n} joints, expected {NUM_JOINTS}"))) }
    };
    count("joints_2d", g.joints_2d.len())?;
    let in_image = match &g.in_image {
        Some(v) => {
            count("in_image", v.len())?;
            std::array::from_fn(|j| v[j] != 0)
        }
        None => [true; NUM_JOINTS],
    };
    for (j, p) in g.joints_2d.iter().enumerate() {
        if !p.iter().all(|v| v.is_finite()) {
            return Err(bad("joints_2d", format!("joint {j} ({}) is not finite", JOINT_NAMES[j])));
        }
        l.joints_2d_px[j] = *p;
    }
    l.labelled_2d = in_image;
    if let Some(j3) = &g.joints_3d_cam_mm {
        count("joints_3d_cam_mm", j3.len())?;
        for (j, p) in j3.iter().enumerate() {
            if !p.iter().all(|v| v.is_finite()) {
                return Err(bad("joints_3d_cam_mm", format!("joint {j} ({}) is not finite", JOINT_NAMES[j])));
            }
            l.joints_3d_mm[j] = *p;
        }
        l.labelled_3d = [true; NUM_JOINTS];
    }
    Ok(())
}
