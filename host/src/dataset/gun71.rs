//! GUN-71, the Grasp UNderstanding dataset (Rogez et al., ICCV 2015): RGB `.jpg` images under
//! `SubjectN/...` whose file name starts with the grasp class, a letter then two digits
//! (`G05...` is class 5, 1..=73 with 51 and 62 unused: 71 classes). Classes 1..=33 are Feix's
//! 33 types in Feix's numbering; the others depend on the object rather than on the hand
//! (the paper evaluates on the 33 and on Cutkosky's 17), and are kept with no Feix label.
//! No joint is labelled; right hands.

use std::path::{Path, PathBuf};

use egograsp::taxonomy::Feix;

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
            let mut l = LabelledImage::unlabelled(f, false);
            l.with_object = Some(true);
            l.feix = if class <= 33 { Feix::new(class).ok() } else { None };
            Ok((l, class))
        })
        .collect()
}
