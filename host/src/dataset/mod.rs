//! Datasets: the project's Ego-Siam format (writer and reader) and loaders of public formats.

pub mod egodexter;
pub mod egosiam;
pub mod freihand;
pub mod ganerated;
pub mod gun71;
pub mod public;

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
    #[error("{}: {message}", path.display())]
    Layout { path: PathBuf, message: String },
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

/// The dataset formats this build reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    EgoSiam,
    Ganerated,
    EgoDexter,
    FreiHand,
    Gun71,
}

impl Kind {
    pub fn name(self) -> &'static str {
        match self {
            Kind::EgoSiam => "egosiam",
            Kind::Ganerated => "ganerated",
            Kind::EgoDexter => "egodexter",
            Kind::FreiHand => "freihand",
            Kind::Gun71 => "gun71",
        }
    }

    pub fn parse(s: &str) -> Option<Kind> {
        [Kind::EgoSiam, Kind::Ganerated, Kind::EgoDexter, Kind::FreiHand, Kind::Gun71]
            .into_iter()
            .find(|k| k.name() == s)
    }
}

/// Which format `dir` holds, from its layout: `dataset.json` (Ego-Siam), `training_xyz.json`
/// (FreiHAND), `noObject/`/`withObject/` (GANerated), sequences with `annotation.txt_3D.txt`
/// (EgoDexter), else `.jpg` files named by grasp class (GUN-71).
pub fn detect(dir: &std::path::Path) -> Result<Kind, DatasetError> {
    if !dir.is_dir() {
        return Err(DatasetError::Layout { path: dir.into(), message: "is not a folder".into() });
    }
    if dir.join("dataset.json").is_file() {
        return Ok(Kind::EgoSiam);
    }
    if freihand::data_root(dir).is_ok() {
        return Ok(Kind::FreiHand);
    }
    if ganerated::data_root(dir).is_ok() {
        return Ok(Kind::Ganerated);
    }
    if egodexter::data_root(dir).is_ok() {
        return Ok(Kind::EgoDexter);
    }
    let mut any = None;
    for e in std::fs::read_dir(dir).map_err(|source| DatasetError::Io { path: dir.into(), source })?.flatten() {
        let name = e.file_name().to_string_lossy().to_string();
        if name.starts_with("Subject") || gun71::class_of(&e.path()).is_ok() {
            any = Some(Kind::Gun71);
        }
    }
    any.ok_or_else(|| DatasetError::Layout {
        path: dir.into(),
        message: "is none of the formats this build reads: egosiam (dataset.json), freihand (training_xyz.json), \
                  ganerated (noObject/, withObject/), egodexter (<sequence>/annotation.txt_3D.txt), gun71 (SubjectN/)"
            .into(),
    })
}

/// What `dataset check` reports for a public-format folder.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct PublicStats {
    pub images: usize,
    pub undecodable: Vec<String>,
    pub with_object: usize,
    pub without_object: usize,
    pub left_hands: usize,
    /// Mean labelled joints per image, 2-D and 3-D.
    pub joints_2d_per_image: f32,
    pub joints_3d_per_image: f32,
    /// Labelled joints outside their image (fraction of the labelled ones).
    pub outside_image: f32,
    /// Image sizes seen, `WxH` and count.
    pub sizes: std::collections::BTreeMap<String, usize>,
    /// GUN-71: images per class; others: images per Feix label where there is one.
    pub per_class: std::collections::BTreeMap<u8, usize>,
}

/// Reads a public-format folder with its loader (labels parsed strictly: a malformed file is
/// an error naming it) and decodes every image, counting those that do not decode.
pub fn check_public(kind: Kind, dir: &std::path::Path) -> Result<PublicStats, DatasetError> {
    use rayon::prelude::*;
    let (images, classes): (Vec<public::LabelledImage>, Vec<Option<u8>>) = match kind {
        Kind::EgoSiam => {
            return Err(DatasetError::Layout { path: dir.into(), message: "is Ego-Siam, not a public format".into() });
        }
        Kind::Ganerated => (ganerated::read(dir, &[])?, Vec::new()),
        Kind::EgoDexter => (egodexter::read(dir)?, Vec::new()),
        Kind::FreiHand => (freihand::read(dir)?, Vec::new()),
        Kind::Gun71 => gun71::read(dir)?.into_iter().map(|(l, c)| (l, Some(c))).unzip(),
    };
    let decoded: Vec<Result<(u32, u32), String>> = images
        .par_iter()
        .map(|l| public::decode_rgb(&l.image).map(|i| i.dimensions()).map_err(|e| e.to_string()))
        .collect();
    let mut s = PublicStats { images: images.len(), ..Default::default() };
    let (mut n2, mut n3, mut outside) = (0usize, 0usize, 0usize);
    for (i, (l, d)) in images.iter().zip(&decoded).enumerate() {
        match d {
            Ok((w, h)) => {
                *s.sizes.entry(format!("{w}x{h}")).or_default() += 1;
                for j in 0..egograsp::skeleton::NUM_JOINTS {
                    let [x, y] = l.joints_2d_px[j];
                    if l.labelled_2d[j] && (x < -0.5 || y < -0.5 || x > *w as f32 - 0.5 || y > *h as f32 - 0.5) {
                        outside += 1;
                    }
                }
            }
            Err(e) => s.undecodable.push(e.clone()),
        }
        match l.with_object {
            Some(true) => s.with_object += 1,
            Some(false) => s.without_object += 1,
            None => {}
        }
        s.left_hands += usize::from(l.left_hand);
        n2 += l.labelled_2d_count();
        n3 += l.labelled_3d.iter().filter(|&&v| v).count();
        if let Some(c) = classes.get(i).copied().flatten().or(l.feix.map(|f| f.number())) {
            *s.per_class.entry(c).or_default() += 1;
        }
    }
    s.joints_2d_per_image = n2 as f32 / s.images.max(1) as f32;
    s.joints_3d_per_image = n3 as f32 / s.images.max(1) as f32;
    s.outside_image = outside as f32 / n2.max(1) as f32;
    Ok(s)
}
