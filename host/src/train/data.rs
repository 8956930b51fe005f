//! Datasets on disk as training input: `--data kind:DIR[@weight]` specs, the items they hold
//! (Ego-Siam pairs or single labelled images), splits by sequence with an overlap check, the
//! content hash that the checkpoint and the model card carry, and a loader benchmark.

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

use image::GrayImage;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use super::sample::{self, Annotated, Augment, Sample};
use crate::dataset::public::{LabelledImage, decode_rgb};
use crate::dataset::{self, DatasetError, Kind, egosiam};
use crate::rng::Rng;
use crate::synth::scene::Visibility;
use egograsp::skeleton::NUM_JOINTS;
use egograsp::taxonomy::Feix;

/// Why a set of training data cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum DataError {
    #[error("--data `{spec}`: {message}")]
    Spec { spec: String, message: String },
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    #[error("{}: {message}", path.display())]
    Split { path: PathBuf, message: String },
    #[error("validation data `{}` overlaps the training data: {message}", path.display())]
    Overlap { path: PathBuf, message: String },
    #[error("{}: {source}", path.display())]
    Io { path: PathBuf, source: std::io::Error },
}

/// The dataset kinds that train: those with 2-D labels of all 21 joints. EgoDexter (fingertips
/// only) and GUN-71 (grasp labels only) are test sets.
pub const TRAINING_KINDS: [Kind; 3] = [Kind::EgoSiam, Kind::Ganerated, Kind::FreiHand];

/// One `--data` entry: `kind:DIR` with an optional sampling weight, `kind:DIR@0.3`.
#[derive(Debug, Clone, PartialEq)]
pub struct DataSpec {
    pub kind: Kind,
    pub path: PathBuf,
    /// Relative share of the data items this source gets (the weights are normalised).
    pub weight: f64,
}

impl DataSpec {
    pub fn parse(text: &str) -> Result<DataSpec, DataError> {
        let bad = |message: String| DataError::Spec { spec: text.to_string(), message };
        let (kind, rest) = text.split_once(':').ok_or_else(|| {
            bad("is not KIND:DIR (e.g. egosiam:data/session1, ganerated:GANeratedHands_Release)".into())
        })?;
        let names = TRAINING_KINDS.map(|k| k.name()).join(", ");
        let kind = match Kind::parse(kind) {
            Some(k) if TRAINING_KINDS.contains(&k) => k,
            Some(k) => {
                return Err(bad(format!(
                    "{} is a test set here (not all 21 joints labelled); training reads {names}",
                    k.name()
                )));
            }
            None => return Err(bad(format!("unknown kind `{kind}`; training reads {names}"))),
        };
        let (path, weight) = match rest.rsplit_once('@') {
            Some((p, w)) => {
                let weight: f64 = w.parse().map_err(|_| bad(format!("weight `{w}` is not a number")))?;
                if !(weight.is_finite() && weight > 0.0) {
                    return Err(bad(format!("weight {w} must be above 0")));
                }
                (p, weight)
            }
            None => (rest, 1.0),
        };
        if path.is_empty() {
            return Err(bad("names no folder".into()));
        }
        Ok(DataSpec { kind, path: PathBuf::from(path), weight })
    }

    /// A comma-separated list of specs.
    pub fn parse_list(text: &str) -> Result<Vec<DataSpec>, DataError> {
        text.split(',').filter(|s| !s.trim().is_empty()).map(|s| DataSpec::parse(s.trim())).collect()
    }
}

/// The files of one image.
#[derive(Debug, Clone)]
pub struct ImageFiles {
    pub rgb: PathBuf,
    pub hand_mask: Option<PathBuf>,
    pub object_mask: Option<PathBuf>,
    /// Whether the object is in this image, where the dataset says.
    pub with_object: Option<bool>,
}

/// The labels every image of an item shares (a pair's are the no-object view's, the paper's).
#[derive(Debug, Clone)]
pub struct Labels {
    pub joints_2d_px: [[f32; 2]; NUM_JOINTS],
    pub labelled_2d: [bool; NUM_JOINTS],
    pub joints_3d_mm: Option<[[f32; 3]; NUM_JOINTS]>,
    pub labelled_3d: [bool; NUM_JOINTS],
    /// Ego-Siam's traced visibility (joints out of view false); None: labelled and inside
    /// the image.
    pub in_view: Option<[bool; NUM_JOINTS]>,
    pub left_hand: bool,
    pub feix: Option<Feix>,
}

/// What training draws: a pair (with the object, without it) or one image.
#[derive(Debug, Clone)]
pub struct Item {
    /// One image, or two: `[with object, without object]`.
    pub images: Vec<ImageFiles>,
    pub labels: Labels,
    /// The recording the item belongs to; splits keep a recording on one side.
    pub group: String,
}

impl Item {
    pub fn is_pair(&self) -> bool {
        self.images.len() == 2
    }

    /// Decodes image `i` into the model's right-hand frame: a left hand is mirrored (image,
    /// masks, x of the 2-D and 3-D labels), as evaluation and the device mirror their crops.
    pub fn load(&self, i: usize) -> Result<Annotated, DatasetError> {
        let files = &self.images[i];
        let rgb = decode_rgb(&files.rgb)?;
        let mask = |p: &Option<PathBuf>| -> Result<Option<GrayImage>, DatasetError> {
            p.as_ref().map(|p| decode_luma(p)).transpose()
        };
        let (hand_mask, object_mask) = (mask(&files.hand_mask)?, mask(&files.object_mask)?);
        let (w, h) = (rgb.width() as f32, rgb.height() as f32);
        let l = &self.labels;
        let in_view = l.in_view.unwrap_or_else(|| {
            std::array::from_fn(|j| {
                let [x, y] = l.joints_2d_px[j];
                l.labelled_2d[j] && x >= -0.5 && y >= -0.5 && x <= w - 0.5 && y <= h - 0.5
            })
        });
        let mut a = Annotated {
            rgb,
            hand_mask,
            object_mask,
            joints_2d_px: l.joints_2d_px,
            joints_3d_mm: l.joints_3d_mm,
            labelled_3d: l.labelled_3d,
            in_view,
            left_hand: l.left_hand,
            feix: l.feix,
        };
        if a.left_hand {
            mirror_to_right(&mut a);
        }
        Ok(a)
    }
}

fn decode_luma(path: &Path) -> Result<GrayImage, DatasetError> {
    let reader = image::ImageReader::open(path).map_err(|source| DatasetError::Io { path: path.into(), source })?;
    let reader = reader.with_guessed_format().map_err(|source| DatasetError::Io { path: path.into(), source })?;
    reader
        .decode()
        .map(|img| img.to_luma8())
        .map_err(|e| DatasetError::Image { path: path.into(), message: e.to_string() })
}

/// Mirrors a left-hand image into the right-hand frame the model is trained in: the image
/// and masks flipped left to right, x' = w − 1 − x in pixel-centre coordinates, and the camera
/// frame's x negated in 3-D.
pub fn mirror_to_right(a: &mut Annotated) {
    let w = a.rgb.width() as f32;
    image::imageops::flip_horizontal_in_place(&mut a.rgb);
    for m in [a.hand_mask.as_mut(), a.object_mask.as_mut()].into_iter().flatten() {
        image::imageops::flip_horizontal_in_place(m);
    }
    for p in a.joints_2d_px.iter_mut() {
        p[0] = w - 1.0 - p[0];
    }
    if let Some(j3) = a.joints_3d_mm.as_mut() {
        for p in j3.iter_mut() {
            p[0] = -p[0];
        }
    }
    a.left_hand = false;
}

/// How a source's items were split.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SplitRecord {
    /// What a group is: `sequence` (a recording, a subject, a FreiHAND sample with its
    /// re-composited versions) or `frame` (Ego-Siam pairs, each an independent moment).
    pub by: String,
    pub groups: usize,
    pub validation_groups: usize,
    pub train_items: usize,
    pub validation_items: usize,
}

/// What a checkpoint and a model card say about one dataset.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SourceRecord {
    pub kind: String,
    pub path: PathBuf,
    pub weight: f64,
    /// Images (a pair counts two) and items (what one draw takes: a pair or an image).
    pub images: usize,
    pub items: usize,
    /// SHA-256 over every file under the folder: relative path, size and the file's own
    /// SHA-256, in path order.
    pub content_sha256: String,
    pub files: usize,
    pub split: SplitRecord,
}

/// One dataset, read and split.
#[derive(Debug)]
pub struct Source {
    pub spec: DataSpec,
    pub record: SourceRecord,
    pub train: Vec<Item>,
    pub validation: Vec<Item>,
}

/// The datasets of a run, shared by the loader's workers.
#[derive(Debug, Default)]
pub struct TrainData {
    pub sources: Vec<Source>,
    /// `--val-data` sources: validation only.
    pub validation_sources: Vec<Source>,
    /// Images that failed to decode (named once each in the log), and the count of failed draws.
    bad_files: Mutex<BTreeMap<PathBuf, String>>,
    failed_draws: AtomicUsize,
}

/// Items of one dataset folder, before the split.
fn read_items(spec: &DataSpec) -> Result<(Vec<Item>, &'static str), DataError> {
    let dir = &spec.path;
    if !dir.is_dir() {
        let message = if dir.exists() { "is not a folder" } else { "does not exist" };
        return Err(DataError::Spec {
            spec: format!("{}:{}", spec.kind.name(), dir.display()),
            message: format!("{} {message}", dir.display()),
        });
    }
    match spec.kind {
        Kind::EgoSiam => egosiam_items(dir),
        Kind::Ganerated => Ok((public_items(dataset::ganerated::read(dir, &[])?), "sequence")),
        Kind::FreiHand => Ok((public_items(dataset::freihand::read(dir)?), "sequence")),
        other => Err(DataError::Spec {
            spec: format!("{}:{}", other.name(), dir.display()),
            message: "is not a training kind".into(),
        }),
    }
}

fn public_items(images: Vec<LabelledImage>) -> Vec<Item> {
    images
        .into_iter()
        .map(|l| Item {
            images: vec![ImageFiles {
                rgb: l.image.clone(),
                hand_mask: None,
                object_mask: None,
                with_object: l.with_object,
            }],
            labels: Labels {
                joints_2d_px: l.joints_2d_px,
                labelled_2d: l.labelled_2d,
                joints_3d_mm: l.labelled_3d.iter().any(|&v| v).then_some(l.joints_3d_mm),
                labelled_3d: l.labelled_3d,
                in_view: None,
                left_hand: l.left_hand,
                feix: l.feix,
            },
            group: l.sequence,
        })
        .collect()
}

/// Frames of a sequence scene (rig, clip) are grouped in blocks of this many consecutive
/// frames: neighbours a few milliseconds apart stay on one side of the split.
pub const SEQUENCE_BLOCK: usize = 64;

fn egosiam_items(dir: &Path) -> Result<(Vec<Item>, &'static str), DataError> {
    let ds = egosiam::read(dir)?;
    let independent = matches!(ds.info.scene.as_str(), "pairs" | "grasps");
    let mut items = Vec::new();
    for f in &ds.frames {
        let group = if independent {
            format!("frame {}", f.index)
        } else {
            let b = f.index / SEQUENCE_BLOCK * SEQUENCE_BLOCK;
            format!("frames {b}..{}", b + SEQUENCE_BLOCK)
        };
        let labels_of = |v: &egosiam::ViewRecord| Labels {
            joints_2d_px: std::array::from_fn(|j| [v.joints_2d_px[j][0] as f32, v.joints_2d_px[j][1] as f32]),
            labelled_2d: [true; NUM_JOINTS],
            joints_3d_mm: Some(std::array::from_fn(|j| v.joints_3d_mm[j].map(|c| c as f32))),
            labelled_3d: [true; NUM_JOINTS],
            in_view: Some(std::array::from_fn(|j| v.visibility[j] != Visibility::OutOfView)),
            left_hand: false,
            feix: Feix::new(f.feix).ok(),
        };
        let optional = |rel: &str| (!rel.is_empty()).then(|| dir.join(rel));
        let files = |v: &egosiam::ViewRecord, with_object: Option<bool>| ImageFiles {
            rgb: dir.join(&v.rgb),
            hand_mask: optional(&v.hand_mask),
            object_mask: optional(&v.object_mask),
            with_object,
        };
        match (f.views.get("with_object"), f.views.get("without_object")) {
            (Some(w), Some(wo)) => {
                // Both images carry the ground-truth view's labels (the no-object one).
                let gt = f.views.get(&f.ground_truth).unwrap_or(wo);
                items.push(Item {
                    images: vec![files(w, Some(true)), files(wo, Some(false))],
                    labels: labels_of(gt),
                    group,
                });
            }
            _ => {
                for (name, v) in &f.views {
                    let with_object = match name.as_str() {
                        "with_object" => Some(true),
                        "without_object" => Some(false),
                        _ => None,
                    };
                    items.push(Item {
                        images: vec![files(v, with_object)],
                        labels: labels_of(v),
                        group: group.clone(),
                    });
                }
            }
        }
    }
    Ok((items, if independent { "frame" } else { "sequence" }))
}

/// SHA-256 over every file under `dir` (relative path, size, the file's SHA-256), in path
/// order, and the number of files.
pub fn content_hash(dir: &Path) -> Result<(String, usize), DataError> {
    use rayon::prelude::*;
    let mut files = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        let rd = std::fs::read_dir(&d).map_err(|source| DataError::Io { path: d.clone(), source })?;
        for e in rd {
            let e = e.map_err(|source| DataError::Io { path: d.clone(), source })?;
            let p = e.path();
            let ft = e.file_type().map_err(|source| DataError::Io { path: p.clone(), source })?;
            if ft.is_dir() {
                stack.push(p);
            } else if ft.is_file() {
                files.push(p);
            }
        }
    }
    files.sort();
    let digests: Vec<(PathBuf, u64, [u8; 32])> = files
        .par_iter()
        .map(|p| {
            let bytes = std::fs::read(p).map_err(|source| DataError::Io { path: p.clone(), source })?;
            Ok((p.strip_prefix(dir).unwrap_or(p).to_path_buf(), bytes.len() as u64, Sha256::digest(&bytes).into()))
        })
        .collect::<Result<_, DataError>>()?;
    let mut h = Sha256::new();
    for (rel, size, d) in &digests {
        h.update(rel.to_string_lossy().as_bytes());
        h.update([0]);
        h.update(size.to_le_bytes());
        h.update(d);
    }
    Ok((hex(&h.finalize()), files.len()))
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// Where group `key` falls, uniform in [0, 1) and fixed for a seed: the same group is on the
/// same side of every run with that seed, whatever else the folder holds.
fn split_position(seed: u64, key: &str) -> f64 {
    let d = Sha256::digest(format!("{seed}:{key}").as_bytes());
    let mut b = [0u8; 8];
    b.copy_from_slice(&d[..8]);
    (u64::from_le_bytes(b) >> 11) as f64 / (1u64 << 53) as f64
}

/// Reads and splits one source: groups whose position is below `validation_share` go to
/// validation (at least one group when the share is above 0, and at least one stays for
/// training).
fn open_source(spec: &DataSpec, validation_share: f64, seed: u64) -> Result<Source, DataError> {
    let (items, by) = read_items(spec)?;
    let (content_sha256, files) = content_hash(&spec.path)?;
    let groups: BTreeSet<String> = items.iter().map(|i| i.group.clone()).collect();
    let mut held: BTreeSet<String> = BTreeSet::new();
    if validation_share > 0.0 {
        if groups.len() < 2 {
            return Err(DataError::Split {
                path: spec.path.clone(),
                message: format!(
                    "holds one {by} only: it cannot be split for validation; pass --val-share 0 or --val-data"
                ),
            });
        }
        let mut pos: Vec<(f64, &str)> = groups.iter().map(|g| (split_position(seed, g), g.as_str())).collect();
        pos.sort_by(|a, b| a.0.total_cmp(&b.0));
        held = pos.iter().filter(|(u, _)| *u < validation_share).map(|(_, g)| g.to_string()).collect();
        if held.is_empty() {
            held.insert(pos[0].1.to_string());
        }
        if held.len() == groups.len() {
            held.remove(pos[pos.len() - 1].1);
        }
    }
    let images = items.iter().map(|i| i.images.len()).sum();
    let n_items = items.len();
    let (validation, train): (Vec<Item>, Vec<Item>) = items.into_iter().partition(|i| held.contains(&i.group));
    let record = SourceRecord {
        kind: spec.kind.name().into(),
        // Absolute, so that a card says which folder wherever it is read.
        path: std::fs::canonicalize(&spec.path).unwrap_or_else(|_| spec.path.clone()),
        weight: spec.weight,
        images,
        items: n_items,
        content_sha256,
        files,
        split: SplitRecord {
            by: by.into(),
            groups: groups.len(),
            validation_groups: held.len(),
            train_items: train.len(),
            validation_items: validation.len(),
        },
    };
    Ok(Source { spec: spec.clone(), record, train, validation })
}

impl TrainData {
    /// Reads the training sources (each split by `validation_share` of its groups, with
    /// `seed`) and the validation-only sources, and refuses validation images that are
    /// training images (the same file, or the same bytes under another name).
    pub fn open(
        train: &[DataSpec],
        validation: &[DataSpec],
        validation_share: f64,
        seed: u64,
    ) -> Result<TrainData, DataError> {
        if !(0.0..1.0).contains(&validation_share) {
            return Err(DataError::Spec {
                spec: format!("--val-share {validation_share}"),
                message: "must be at least 0 and below 1".into(),
            });
        }
        let sources = train.iter().map(|s| open_source(s, validation_share, seed)).collect::<Result<Vec<_>, _>>()?;
        let validation_sources = validation.iter().map(|s| open_source(s, 0.0, seed)).collect::<Result<Vec<_>, _>>()?;
        let data = TrainData { sources, validation_sources, ..Default::default() };
        data.check_overlap()?;
        Ok(data)
    }

    fn check_overlap(&self) -> Result<(), DataError> {
        if self.validation_sources.is_empty() {
            return Ok(());
        }
        let canon = |p: &Path| std::fs::canonicalize(p).unwrap_or_else(|_| p.to_path_buf());
        let train_files: Vec<&Path> =
            self.sources.iter().flat_map(|s| &s.train).flat_map(|i| &i.images).map(|f| f.rgb.as_path()).collect();
        let by_path: HashMap<PathBuf, &Path> = train_files.iter().map(|p| (canon(p), *p)).collect();
        let size = |p: &Path| std::fs::metadata(p).map(|m| m.len()).unwrap_or(u64::MAX);
        let mut by_size: HashMap<u64, Vec<&Path>> = HashMap::new();
        for p in &train_files {
            by_size.entry(size(p)).or_default().push(p);
        }
        let digest = |p: &Path| std::fs::read(p).map(|b| <[u8; 32]>::from(Sha256::digest(&b))).ok();
        for src in &self.validation_sources {
            for v in src.validation.iter().chain(&src.train).flat_map(|i| &i.images) {
                if let Some(t) = by_path.get(&canon(&v.rgb)) {
                    return Err(DataError::Overlap {
                        path: src.spec.path.clone(),
                        message: format!("{} is a training image ({})", v.rgb.display(), t.display()),
                    });
                }
                if let Some(same) = by_size.get(&size(&v.rgb)) {
                    let dv = digest(&v.rgb);
                    if let Some(t) = same.iter().find(|t| dv.is_some() && digest(t) == dv) {
                        return Err(DataError::Overlap {
                            path: src.spec.path.clone(),
                            message: format!(
                                "{} has the same bytes as training image {}",
                                v.rgb.display(),
                                t.display()
                            ),
                        });
                    }
                }
            }
        }
        Ok(())
    }

    pub fn records(&self) -> Vec<SourceRecord> {
        self.sources.iter().map(|s| s.record.clone()).collect()
    }

    pub fn validation_records(&self) -> Vec<SourceRecord> {
        self.validation_sources.iter().map(|s| s.record.clone()).collect()
    }

    /// The validation items: the held-out groups of the training sources and every item of
    /// the validation-only sources.
    pub fn validation_items(&self) -> Vec<&Item> {
        self.sources
            .iter()
            .flat_map(|s| &s.validation)
            .chain(self.validation_sources.iter().flat_map(|s| s.validation.iter().chain(&s.train)))
            .collect()
    }

    /// The validation groups per source (the split as a list), for `split.json`.
    pub fn split_listing(&self) -> serde_json::Value {
        let list = |s: &Source| {
            let groups: BTreeSet<&str> = s.validation.iter().map(|i| i.group.as_str()).collect();
            serde_json::json!({
                "kind": s.record.kind,
                "path": s.record.path,
                "content_sha256": s.record.content_sha256,
                "split_by": s.record.split.by,
                "validation_groups": groups,
            })
        };
        serde_json::json!({
            "training_sources": self.sources.iter().map(list).collect::<Vec<_>>(),
            "validation_sources": self.validation_sources.iter().map(|s| serde_json::json!({
                "kind": s.record.kind, "path": s.record.path, "content_sha256": s.record.content_sha256,
            })).collect::<Vec<_>>(),
        })
    }

    /// Items whose images failed to decode so far (each file named once in the log).
    pub fn failed_draws(&self) -> usize {
        self.failed_draws.load(Ordering::Relaxed)
    }

    pub fn bad_files(&self) -> Vec<(PathBuf, String)> {
        self.bad_files.lock().map(|m| m.iter().map(|(p, e)| (p.clone(), e.clone())).collect()).unwrap_or_default()
    }

    fn note_failure(&self, item: &Item, e: &DatasetError) {
        self.failed_draws.fetch_add(1, Ordering::Relaxed);
        let path = item.images.first().map(|f| f.rgb.clone()).unwrap_or_default();
        if let Ok(mut m) = self.bad_files.lock()
            && !m.contains_key(&path)
        {
            log::warn!("{e}; skipped (counted, drawn again)");
            m.insert(path, e.to_string());
        }
    }

    /// A training item drawn with `rng`: the source by weight (only where there are several),
    /// then uniformly among its training items. An item that fails to decode is counted and
    /// another drawn; after `MAX_REDRAWS` failures in a row the step fails.
    fn draw(&self, rng: &mut Rng) -> Result<(&Item, Vec<Annotated>), DataError> {
        const MAX_REDRAWS: usize = 32;
        let live: Vec<&Source> = self.sources.iter().filter(|s| !s.train.is_empty()).collect();
        let total: f64 = live.iter().map(|s| s.spec.weight).sum();
        let mut last = None;
        for _ in 0..MAX_REDRAWS {
            let src = if live.len() > 1 {
                let mut u = rng.f64() * total;
                let mut chosen = live[live.len() - 1];
                for s in &live {
                    if u < s.spec.weight {
                        chosen = s;
                        break;
                    }
                    u -= s.spec.weight;
                }
                chosen
            } else {
                live.first().copied().ok_or_else(|| DataError::Split {
                    path: self.sources.first().map(|s| s.spec.path.clone()).unwrap_or_default(),
                    message: "no training item is left after the split".into(),
                })?
            };
            let item = &src.train[(rng.next_u64() % src.train.len() as u64) as usize];
            match (0..item.images.len()).map(|i| item.load(i)).collect::<Result<Vec<_>, _>>() {
                Ok(images) => return Ok((item, images)),
                Err(e) => {
                    self.note_failure(item, &e);
                    last = Some(e);
                }
            }
        }
        Err(DataError::Split {
            path: last.as_ref().map(|_| PathBuf::from("training data")).unwrap_or_default(),
            message: format!(
                "{MAX_REDRAWS} draws in a row failed to decode (last: {})",
                last.map(|e| e.to_string()).unwrap_or_default()
            ),
        })
    }

    /// The samples of one pair slot `k` of a step, in `mode`: a pair item gives both images
    /// with one warp (pairs mode) or one of them (single mode); single items fill the slot
    /// with two independent images, so sets without pairs train in single mode in the same run.
    pub fn slot_samples(
        &self,
        mode: super::Mode,
        aug: &Augment,
        input_size: u32,
        k: u64,
        rng: &mut Rng,
        out: &mut Vec<Sample>,
    ) -> Result<(), DataError> {
        let (item, images) = self.draw(rng)?;
        match (mode, item.is_pair()) {
            (super::Mode::Pairs, true) => {
                // The very draws `step_samples` makes for a synthetic pair, so that the frames
                // of an Ego-Siam folder train exactly as the same frames rendered on the fly.
                let mut r1 = Rng::derive(rng.next_u64(), k);
                let mut r2 = r1.clone();
                out.push(sample::make_sample(&images[0], aug, input_size, &mut r1));
                out.push(sample::make_sample(&images[1], aug, input_size, &mut r2));
            }
            (super::Mode::RandomPairs, true) => {
                let (other, other_images) = self.draw(rng)?;
                let without = if other.is_pair() { &other_images[1] } else { &other_images[0] };
                let mut r = Rng::derive(rng.next_u64(), k);
                out.push(sample::make_sample(&images[0], aug, input_size, &mut r));
                out.push(sample::make_sample(without, aug, input_size, &mut r));
            }
            (_, pair) => {
                let pick =
                    |rng: &mut Rng, is_pair: bool| -> usize { if is_pair { usize::from(rng.f64() >= 0.5) } else { 0 } };
                let first = pick(rng, pair);
                let mut r = Rng::derive(rng.next_u64(), k);
                out.push(sample::make_sample(&images[first], aug, input_size, &mut r));
                let (second, second_images) = self.draw(rng)?;
                let i = pick(rng, second.is_pair());
                let mut r = Rng::derive(rng.next_u64(), k);
                out.push(sample::make_sample(&second_images[i], aug, input_size, &mut r));
            }
        }
        Ok(())
    }

    /// The validation samples, unaugmented, split by whether the object is in the image
    /// (images that do not say count as without): at most `max_items` items, evenly spaced.
    pub fn validation_samples(&self, input_size: u32, max_items: usize) -> (Vec<Sample>, Vec<Sample>) {
        let items = self.validation_items();
        let n = items.len().min(max_items.max(1));
        let none = Augment::none();
        let (mut with, mut without) = (Vec::new(), Vec::new());
        for i in 0..n {
            let item = items[i * items.len() / n];
            for (k, files) in item.images.iter().enumerate() {
                match item.load(k) {
                    Ok(a) => {
                        let s = sample::make_sample(&a, &none, input_size, &mut Rng::new(i as u64));
                        if files.with_object == Some(true) { with.push(s) } else { without.push(s) }
                    }
                    Err(e) => self.note_failure(item, &e),
                }
            }
        }
        (with, without)
    }
}

/// The training data in words, for the model card: every dataset with its hash, the mix and
/// the split.
pub fn describe(cfg: &super::TrainConfig) -> String {
    let one = |r: &SourceRecord| {
        format!(
            "{}:{} ({} images in {} items, {} files, sha256 {}, weight {}, split by {}: {} of {} groups held out = {} items)",
            r.kind,
            r.path.display(),
            r.images,
            r.items,
            r.files,
            r.content_sha256,
            r.weight,
            r.split.by,
            r.split.validation_groups,
            r.split.groups,
            r.split.validation_items
        )
    };
    let mut out = format!(
        "datasets: {}; synthetic share {}",
        cfg.data.iter().map(one).collect::<Vec<_>>().join(", "),
        cfg.synthetic_share
    );
    if !cfg.val_data.is_empty() {
        out.push_str(&format!("; validation-only: {}", cfg.val_data.iter().map(one).collect::<Vec<_>>().join(", ")));
    }
    out
}

/// What `data-bench` measures: the loader's samples per second with each worker count, beside
/// the training step's own rate on the same samples.
#[derive(Debug, Clone, Serialize)]
pub struct BenchReport {
    /// (workers, samples per second) of the loader alone.
    pub loader: Vec<(usize, f64)>,
    pub train_samples_per_sec: f64,
    pub train_step_secs_median: f64,
    pub samples_per_step: usize,
}

/// Times the loader (`steps` batches after two of warm-up) with each worker count in
/// `workers`, then `train_steps` training steps of `cfg.net` on batches it made.
pub fn bench(
    cfg: &super::TrainConfig,
    aug: &Augment,
    data: &std::sync::Arc<TrainData>,
    workers: &[usize],
    steps: usize,
    train_steps: usize,
) -> Result<BenchReport, super::TrainError> {
    use burn::optim::{AdamWConfig, GradientsParams};
    let per_step = 2 * cfg.pairs_per_step;
    let mut loader_rates = Vec::new();
    let mut batches = Vec::new();
    for &w in workers {
        let mut c = cfg.clone();
        c.workers = w.max(1);
        c.steps = steps + 2;
        let mut loader = super::Loader::start_with(&c, aug, Some(data.clone()), 0);
        for _ in 0..2 {
            batches.push(loader.next_batch()?);
        }
        let t = std::time::Instant::now();
        for _ in 0..steps {
            loader.next_batch()?;
        }
        loader_rates.push((w, (steps * per_step) as f64 / t.elapsed().as_secs_f64().max(1e-9)));
    }
    let device = super::compute_device().autodiff();
    device.seed(cfg.seed);
    let mut net = super::model::HandNet::new(&cfg.net, &device);
    let mut optim = AdamWConfig::new().with_weight_decay(cfg.weight_decay as f32).init();
    let mut times = Vec::new();
    for s in 0..train_steps + 1 {
        let batch = &batches[s % batches.len().max(1)];
        let t = std::time::Instant::now();
        let l = super::losses(&net, batch, cfg.pose_weight, &device);
        let grads = GradientsParams::from_grads(l.total.backward(), &net);
        net = optim.step(cfg.learning_rate, net, grads);
        if s > 0 {
            times.push(t.elapsed().as_secs_f64());
        }
    }
    times.sort_by(f64::total_cmp);
    let median = times.get(times.len() / 2).copied().unwrap_or(f64::NAN);
    Ok(BenchReport {
        loader: loader_rates,
        train_samples_per_sec: per_step as f64 / median,
        train_step_secs_median: median,
        samples_per_step: per_step,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn specs_parse_with_weights_and_refuse_unknown_or_test_kinds() {
        let s = DataSpec::parse("egosiam:/data/a@0.3").unwrap();
        assert_eq!((s.kind, s.path.as_path(), s.weight), (Kind::EgoSiam, Path::new("/data/a"), 0.3));
        let l = DataSpec::parse_list("ganerated:G,freihand:F@2").unwrap();
        assert_eq!(l.len(), 2);
        assert_eq!((l[1].kind, l[1].weight), (Kind::FreiHand, 2.0));
        for (spec, want) in [
            ("coco:/x", "unknown kind `coco`"),
            ("egodexter:/x", "egodexter is a test set"),
            ("gun71:/x", "gun71 is a test set"),
            ("/just/a/path", "is not KIND:DIR"),
            ("egosiam:/x@-1", "must be above 0"),
            ("egosiam:/x@many", "`many` is not a number"),
            ("egosiam:", "names no folder"),
        ] {
            let e = DataSpec::parse(spec).unwrap_err().to_string();
            assert!(e.contains(spec) && e.contains(want), "{spec}: {e}");
        }
    }

    #[test]
    fn split_positions_are_fixed_per_seed_and_spread() {
        assert_eq!(split_position(1, "seq 3"), split_position(1, "seq 3"));
        assert_ne!(split_position(1, "seq 3"), split_position(2, "seq 3"));
        let below = (0..1000).filter(|i| split_position(7, &format!("frame {i}")) < 0.1).count();
        assert!((70..130).contains(&below), "{below} of 1000 below 0.1");
    }
}
