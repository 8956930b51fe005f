//! The Ego-Siam dataset format (docs/dataset-format.md): paired egocentric views of one hand
//! pose with and without the object, sharing the ground truth of the view without it.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::{DatasetError, read_json};
use crate::camera::Camera;
use crate::synth::scene::{View, Visibility};
use egograsp::skeleton::NUM_JOINTS;

pub const FORMAT: &str = "egosiam";
pub const FORMAT_VERSION: u32 = 1;

/// `dataset.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DatasetInfo {
    pub format: String,
    pub version: u32,
    pub scene: String,
    pub seed: u64,
    pub count: usize,
    pub width: u32,
    pub height: u32,
    pub generator: String,
}

/// The hand model parameters that generated a frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HandRecord {
    pub theta: Vec<f64>,
    pub gamma: Vec<f64>,
    pub phi: Vec<f64>,
}

/// One view of a frame: its files, camera and annotation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ViewRecord {
    pub rgb: String,
    /// Empty (or absent) where the view has none, as in annotated captures.
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub hand_mask: String,
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub object_mask: String,
    /// 16-bit PNG, millimetres, 0 where nothing was hit; empty where there is none.
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub depth: String,
    pub camera: Camera,
    pub joints_2d_px: Vec<[f64; 2]>,
    /// Camera frame, millimetres.
    pub joints_3d_mm: Vec<[f64; 3]>,
    pub visibility: Vec<Visibility>,
}

/// `frames/NNNNNN.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FrameRecord {
    pub version: u32,
    pub index: usize,
    /// Feix 1–33; 0 where the frame has no grasp label (an annotated capture).
    pub feix: u8,
    pub feix_name: String,
    pub cutkosky: u8,
    pub hand: HandRecord,
    /// `with_object`, `without_object`, or camera names of a rig.
    pub views: BTreeMap<String, ViewRecord>,
    /// The view whose annotation is the ground truth of all views (the paper's pairs share the
    /// annotation of the view without the object).
    pub ground_truth: String,
    /// Scene `rig`: pose of the ArUco cube (`cube.json`) in the world frame.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cube_from_world: Option<RigidRecord>,
    /// Scene `clip`: time of the frame since the clip's start, seconds.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub time_s: Option<f64>,
}

/// A rigid transform: x_to = rotation · x_from + translation_mm (rotation row-major).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RigidRecord {
    pub rotation: [[f64; 3]; 3],
    pub translation_mm: [f64; 3],
}

/// One line of `pairs.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PairEntry {
    pub index: usize,
    pub annotation: String,
    pub with_object: String,
    pub without_object: String,
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> DatasetError + '_ {
    move |source| DatasetError::Io { path: path.to_path_buf(), source }
}

/// Writes a dataset folder.
#[derive(Debug)]
pub struct Writer {
    pub dir: PathBuf,
}

impl Writer {
    /// Creates `dir/frames/` (the folder may exist; files in it are replaced).
    pub fn create(dir: &Path) -> Result<Self, DatasetError> {
        std::fs::create_dir_all(dir.join("frames")).map_err(io(dir))?;
        // Fail early on an unwritable folder, naming it.
        let probe = dir.join(".write-test");
        std::fs::write(&probe, b"").map_err(io(dir))?;
        std::fs::remove_file(&probe).map_err(io(&probe))?;
        Ok(Writer { dir: dir.to_path_buf() })
    }

    /// Writes one view's images under `frames/` and returns its record.
    pub fn write_view(&self, stem: &str, view: &View) -> Result<ViewRecord, DatasetError> {
        let names = [
            format!("frames/{stem}.png"),
            format!("frames/{stem}_hand.png"),
            format!("frames/{stem}_object.png"),
            format!("frames/{stem}_depth.png"),
        ];
        let save = |rel: &str, img: &dyn Fn(&Path) -> image::ImageResult<()>| -> Result<(), DatasetError> {
            let path = self.dir.join(rel);
            img(&path).map_err(|e| DatasetError::Image { path, message: e.to_string() })
        };
        save(&names[0], &|p| view.render.rgb.save(p))?;
        save(&names[1], &|p| view.render.hand_mask.save(p))?;
        save(&names[2], &|p| view.render.object_mask.save(p))?;
        let (w, h) = view.render.rgb.dimensions();
        let depth = image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_fn(w, h, |x, y| {
            image::Luma([view.render.depth_mm[(y * w + x) as usize].round().clamp(0.0, 65535.0) as u16])
        });
        save(&names[3], &|p| depth.save(p))?;
        Ok(ViewRecord {
            rgb: names[0].clone(),
            hand_mask: names[1].clone(),
            object_mask: names[2].clone(),
            depth: names[3].clone(),
            camera: view.camera,
            joints_2d_px: view.joints_2d_px.iter().map(|p| [p.x, p.y]).collect(),
            joints_3d_mm: view.joints_3d_mm.iter().map(|p| [p.x, p.y, p.z]).collect(),
            visibility: view.visibility.to_vec(),
        })
    }

    pub fn write_frame(&self, record: &FrameRecord) -> Result<String, DatasetError> {
        let rel = format!("frames/{:06}.json", record.index);
        write_json(&self.dir.join(&rel), record)?;
        Ok(rel)
    }

    pub fn finish(&self, info: &DatasetInfo, pairs: &[PairEntry]) -> Result<(), DatasetError> {
        if !pairs.is_empty() {
            write_json(&self.dir.join("pairs.json"), &pairs)?;
        }
        write_json(&self.dir.join("dataset.json"), info)
    }
}

fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<(), DatasetError> {
    let text = serde_json::to_string_pretty(value)
        .map_err(|e| DatasetError::Json { path: path.to_path_buf(), message: e.to_string() })?;
    std::fs::write(path, text + "\n").map_err(io(path))
}

/// A dataset read back and checked.
#[derive(Debug, Clone)]
pub struct Dataset {
    pub dir: PathBuf,
    pub info: DatasetInfo,
    pub frames: Vec<FrameRecord>,
}

/// Reads and validates an Ego-Siam folder: every frame file present and well-formed, 21
/// joints per view, the ground-truth view present, the files it names present.
pub fn read(dir: &Path) -> Result<Dataset, DatasetError> {
    let info_path = dir.join("dataset.json");
    let info: DatasetInfo = read_json(&info_path)?;
    let field =
        |field: &str, message: String| DatasetError::Field { path: info_path.clone(), field: field.into(), message };
    if info.format != FORMAT {
        return Err(field("format", format!("is `{}`, expected `{FORMAT}`", info.format)));
    }
    if info.version != FORMAT_VERSION {
        return Err(field("version", format!("is {}, this build reads {FORMAT_VERSION}", info.version)));
    }
    let mut frames = Vec::with_capacity(info.count);
    for index in 0..info.count {
        let path = dir.join(format!("frames/{index:06}.json"));
        let frame: FrameRecord = read_json(&path)?;
        let bad = |field: String, message: String| DatasetError::Field { path: path.clone(), field, message };
        if frame.index != index {
            return Err(bad("index".into(), format!("is {}, expected {index}", frame.index)));
        }
        if frame.feix != 0 && egograsp::taxonomy::Feix::new(frame.feix).is_err() {
            return Err(bad("feix".into(), format!("{} is not a Feix type (1..=33, or 0: no label)", frame.feix)));
        }
        if !frame.views.contains_key(&frame.ground_truth) {
            return Err(bad(
                "ground_truth".into(),
                format!("names view `{}` which is not in `views`", frame.ground_truth),
            ));
        }
        for (name, v) in &frame.views {
            for (f, n) in [
                ("joints_2d_px", v.joints_2d_px.len()),
                ("joints_3d_mm", v.joints_3d_mm.len()),
                ("visibility", v.visibility.len()),
            ] {
                if n != NUM_JOINTS {
                    return Err(bad(format!("views.{name}.{f}"), format!("has {n} entries, expected {NUM_JOINTS}")));
                }
            }
            for rel in [&v.rgb, &v.hand_mask, &v.object_mask, &v.depth] {
                if (rel == &v.rgb || !rel.is_empty()) && !dir.join(rel).is_file() {
                    return Err(bad(format!("views.{name}"), format!("names `{rel}`, which does not exist")));
                }
            }
        }
        frames.push(frame);
    }
    Ok(Dataset { dir: dir.to_path_buf(), info, frames })
}
