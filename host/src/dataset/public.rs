//! What the public-format loaders share: one labelled image in the canonical joint order,
//! strict parsing of the plain-text label files, and image decoding with a typed error.

use std::path::{Path, PathBuf};

use egograsp::skeleton::{JOINT_NAMES, NUM_JOINTS};
use egograsp::taxonomy::Feix;

use super::DatasetError;
use crate::train::sample::Annotated;

/// One image of a public dataset with its labels mapped to `egograsp::skeleton`'s order.
/// Joints a dataset does not label (EgoDexter labels fingertips only, GUN-71 no joint at
/// all) have their `labelled_*` flag false and zero coordinates.
#[derive(Debug, Clone, PartialEq)]
pub struct LabelledImage {
    pub image: PathBuf,
    /// Image pixels, pixel-centre convention (OpenCV's), in the image as stored.
    pub joints_2d_px: [[f32; 2]; NUM_JOINTS],
    pub labelled_2d: [bool; NUM_JOINTS],
    /// The colour camera's frame, millimetres.
    pub joints_3d_mm: [[f32; 3]; NUM_JOINTS],
    pub labelled_3d: [bool; NUM_JOINTS],
    /// The hand in the image is a left hand (the model sees it mirrored).
    pub left_hand: bool,
    /// Whether an object is held, where the dataset says.
    pub with_object: Option<bool>,
    /// The grasp label in Feix's taxonomy, where the dataset has one inside it.
    pub feix: Option<Feix>,
    /// The recording this image belongs to (a sequence, a subject, or one FreiHAND sample
    /// with its re-composited versions): training splits by it, never by frame.
    pub sequence: String,
}

impl LabelledImage {
    /// An image with no joint labelled.
    pub fn unlabelled(image: PathBuf, left_hand: bool) -> Self {
        let sequence =
            image.parent().and_then(|p| p.file_name()).map(|n| n.to_string_lossy().to_string()).unwrap_or_default();
        LabelledImage {
            sequence,
            image,
            joints_2d_px: [[0.0; 2]; NUM_JOINTS],
            labelled_2d: [false; NUM_JOINTS],
            joints_3d_mm: [[0.0; 3]; NUM_JOINTS],
            labelled_3d: [false; NUM_JOINTS],
            left_hand,
            with_object: None,
            feix: None,
        }
    }

    pub fn labelled_2d_count(&self) -> usize {
        self.labelled_2d.iter().filter(|&&l| l).count()
    }

    /// Decodes the image; a file that does not decode is a `DatasetError::Image` naming it,
    /// which evaluation counts and skips.
    pub fn load(&self) -> Result<Annotated, DatasetError> {
        let rgb = decode_rgb(&self.image)?;
        let (w, h) = (rgb.width() as f32, rgb.height() as f32);
        let in_view = std::array::from_fn(|j| {
            let [x, y] = self.joints_2d_px[j];
            self.labelled_2d[j] && x >= -0.5 && y >= -0.5 && x <= w - 0.5 && y <= h - 0.5
        });
        Ok(Annotated {
            rgb,
            hand_mask: None,
            object_mask: None,
            joints_2d_px: self.joints_2d_px,
            joints_3d_mm: self.labelled_3d.iter().any(|&l| l).then_some(self.joints_3d_mm),
            labelled_3d: self.labelled_3d,
            in_view,
            left_hand: self.left_hand,
            feix: self.feix,
        })
    }
}

/// Decodes any image file the `image` crate reads, to RGB.
pub fn decode_rgb(path: &Path) -> Result<image::RgbImage, DatasetError> {
    let reader = image::ImageReader::open(path).map_err(|source| DatasetError::Io { path: path.into(), source })?;
    let reader = reader.with_guessed_format().map_err(|source| DatasetError::Io { path: path.into(), source })?;
    reader
        .decode()
        .map(|img| img.to_rgb8())
        .map_err(|e| DatasetError::Image { path: path.into(), message: e.to_string() })
}

/// Reads a whole text file, naming it on failure.
pub fn read_text(path: &Path) -> Result<String, DatasetError> {
    std::fs::read_to_string(path).map_err(|source| DatasetError::Io { path: path.into(), source })
}

/// The name of value `i` of a flat per-joint list with `dims` coordinates per joint, for
/// error messages: `joint 8 (index_tip) y`.
pub fn value_name(i: usize, dims: usize) -> String {
    let j = i / dims;
    let axis = ["x", "y", "z"][i % dims];
    match JOINT_NAMES.get(j) {
        Some(name) => format!("joint {j} ({name}) {axis}"),
        None => format!("value {i}"),
    }
}

/// Parses `text` as exactly `expected` numbers separated by commas, semicolons or
/// whitespace. Errors name `path`, the line (1-based) and the value.
pub fn parse_numbers(
    path: &Path,
    line: usize,
    text: &str,
    expected: usize,
    name: impl Fn(usize) -> String,
) -> Result<Vec<f32>, DatasetError> {
    let field = |f: String, message: String| DatasetError::Field { path: path.into(), field: f, message };
    let mut out = Vec::with_capacity(expected);
    for token in text.split([',', ';', ' ', '\t', '\r', '\n']).filter(|t| !t.is_empty()) {
        let i = out.len();
        if i == expected {
            return Err(field(format!("line {line}"), format!("has more than {expected} values (`{}`)", text.trim())));
        }
        let v: f32 = token
            .parse()
            .map_err(|_| field(format!("line {line}, {}", name(i)), format!("`{token}` is not a number")))?;
        if !v.is_finite() {
            return Err(field(format!("line {line}, {}", name(i)), format!("`{token}` is not finite")));
        }
        out.push(v);
    }
    if out.len() != expected {
        return Err(field(format!("line {line}"), format!("has {} values, expected {expected}", out.len())));
    }
    Ok(out)
}

/// The entries of `dir` sorted by name; errors name the folder.
pub fn sorted_entries(dir: &Path) -> Result<Vec<PathBuf>, DatasetError> {
    let rd = std::fs::read_dir(dir).map_err(|source| DatasetError::Io { path: dir.into(), source })?;
    let mut out = Vec::new();
    for e in rd {
        let e = e.map_err(|source| DatasetError::Io { path: dir.into(), source })?;
        out.push(e.path());
    }
    out.sort();
    Ok(out)
}

/// A folder that is not the layout a loader expects.
pub fn layout_error(path: &Path, message: impl Into<String>) -> DatasetError {
    DatasetError::Layout { path: path.into(), message: message.into() }
}
