//! Grasp taxonomies: Feix et al.'s 33 grasp types and the 17-class Cutkosky set, with the 33→17 map as data.
//!
//! Feix numbers follow "The GRASP Taxonomy of Human Grasp Types" (Feix, Romero, Schmiedmayer,
//! Dollar, Kragic; IEEE THMS 2016), whose types 1-16 are Cutkosky's (1989) leaves. The paper
//! evaluates a 17-class Cutkosky set; we take Cutkosky's 16 leaves with his non-prehensile
//! node split into Hook (15) and Platform (17), and map each of Feix's types 17-33 to the
//! Cutkosky leaf with the same opposition and object shape (ARCHITECTURE.md, "Taxonomy").

use serde::{Deserialize, Serialize};

/// Number of Feix grasp types.
pub const NUM_FEIX: usize = 33;
/// Number of classes in the Cutkosky set used by the paper.
pub const NUM_CUTKOSKY: usize = 17;

/// Power, intermediate or precision grasp (Feix's first split).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum GraspKind {
    Power,
    Intermediate,
    Precision,
}

/// Feix's opposition type: where the object is held against.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Opposition {
    Palm,
    Pad,
    Side,
}

/// One row of the Feix table.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FeixInfo {
    /// Feix number, 1..=33.
    pub number: u8,
    pub name: &'static str,
    pub kind: GraspKind,
    pub opposition: Opposition,
    /// Cutkosky class number, 1..=17.
    pub cutkosky: u8,
}

use GraspKind::{Intermediate as I, Power as P, Precision as R};
use Opposition::{Pad, Palm, Side};

/// The Feix table, in Feix order, with each type's Cutkosky class. This is the 33→17 map.
pub const FEIX: [FeixInfo; NUM_FEIX] = [
    f(1, "Large Diameter", P, Palm, 1),
    f(2, "Small Diameter", P, Palm, 2),
    f(3, "Medium Wrap", P, Palm, 3),
    f(4, "Adducted Thumb", P, Palm, 4),
    f(5, "Light Tool", P, Palm, 5),
    f(6, "Prismatic 4 Finger", R, Pad, 6),
    f(7, "Prismatic 3 Finger", R, Pad, 7),
    f(8, "Prismatic 2 Finger", R, Pad, 8),
    f(9, "Palmar Pinch", R, Pad, 9),
    f(10, "Power Disk", P, Palm, 10),
    f(11, "Power Sphere", P, Palm, 11),
    f(12, "Precision Disk", R, Pad, 12),
    f(13, "Precision Sphere", R, Pad, 13),
    f(14, "Tripod", R, Pad, 14),
    f(15, "Fixed Hook", P, Palm, 15),
    f(16, "Lateral", I, Side, 16),
    f(17, "Index Finger Extension", P, Palm, 5),
    f(18, "Extension Type", P, Pad, 6),
    f(19, "Distal Type", P, Pad, 5),
    f(20, "Writing Tripod", R, Side, 14),
    f(21, "Tripod Variation", I, Side, 14),
    f(22, "Parallel Extension", R, Pad, 6),
    f(23, "Adduction Grip", I, Side, 16),
    f(24, "Tip Pinch", R, Pad, 9),
    f(25, "Lateral Tripod", I, Side, 16),
    f(26, "Sphere 4 Finger", P, Pad, 11),
    f(27, "Quadpod", R, Pad, 13),
    f(28, "Sphere 3 Finger", P, Pad, 11),
    f(29, "Stick", I, Side, 16),
    f(30, "Palmar", P, Palm, 17),
    f(31, "Ring", P, Pad, 10),
    f(32, "Ventral", I, Side, 16),
    f(33, "Inferior Pincer", R, Pad, 9),
];

const fn f(number: u8, name: &'static str, kind: GraspKind, opposition: Opposition, cutkosky: u8) -> FeixInfo {
    FeixInfo { number, name, kind, opposition, cutkosky }
}

/// Cutkosky class names, class `n` at index `n - 1`.
pub const CUTKOSKY_NAMES: [&str; NUM_CUTKOSKY] = [
    "Large Diameter",
    "Small Diameter",
    "Medium Wrap",
    "Adducted Thumb",
    "Light Tool",
    "Thumb-4 Finger",
    "Thumb-3 Finger",
    "Thumb-2 Finger",
    "Thumb-Index Finger",
    "Power Disk",
    "Power Sphere",
    "Precision Disk",
    "Precision Sphere",
    "Tripod",
    "Hook",
    "Lateral Pinch",
    "Platform",
];

/// A Feix grasp type, 1..=33.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(try_from = "u8", into = "u8")]
pub struct Feix(u8);

/// A Cutkosky class, 1..=17.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(try_from = "u8", into = "u8")]
pub struct Cutkosky(u8);

/// A grasp number outside its taxonomy's range.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("grasp number {number} is outside {taxonomy}'s range 1..={max}")]
pub struct GraspNumberError {
    pub number: i64,
    pub taxonomy: &'static str,
    pub max: usize,
}

impl Feix {
    /// Feix type 1.
    pub const LARGE_DIAMETER: Feix = Feix(1);

    /// Every Feix type, in order.
    pub fn all() -> impl Iterator<Item = Feix> {
        (1..=NUM_FEIX as u8).map(Feix)
    }
    pub fn new(number: u8) -> Result<Self, GraspNumberError> {
        if (1..=NUM_FEIX as u8).contains(&number) {
            Ok(Feix(number))
        } else {
            Err(GraspNumberError { number: number.into(), taxonomy: "feix33", max: NUM_FEIX })
        }
    }
    /// From a zero-based class index (a classifier's output position).
    pub fn from_index(index: usize) -> Result<Self, GraspNumberError> {
        u8::try_from(index + 1)
            .map_err(|_| GraspNumberError { number: index as i64 + 1, taxonomy: "feix33", max: NUM_FEIX })
            .and_then(Feix::new)
    }
    pub fn number(self) -> u8 {
        self.0
    }
    pub fn index(self) -> usize {
        usize::from(self.0) - 1
    }
    pub fn info(self) -> &'static FeixInfo {
        &FEIX[self.index()]
    }
    pub fn name(self) -> &'static str {
        self.info().name
    }
    /// The Cutkosky class this type belongs to.
    pub fn cutkosky(self) -> Cutkosky {
        Cutkosky(self.info().cutkosky)
    }
}

impl Cutkosky {
    pub fn all() -> impl Iterator<Item = Cutkosky> {
        (1..=NUM_CUTKOSKY as u8).map(Cutkosky)
    }
    pub fn new(number: u8) -> Result<Self, GraspNumberError> {
        if (1..=NUM_CUTKOSKY as u8).contains(&number) {
            Ok(Cutkosky(number))
        } else {
            Err(GraspNumberError { number: number.into(), taxonomy: "cutkosky17", max: NUM_CUTKOSKY })
        }
    }
    pub fn number(self) -> u8 {
        self.0
    }
    pub fn index(self) -> usize {
        usize::from(self.0) - 1
    }
    pub fn name(self) -> &'static str {
        CUTKOSKY_NAMES[self.index()]
    }
    /// The Feix types that map to this class.
    pub fn members(self) -> impl Iterator<Item = Feix> {
        Feix::all().filter(move |f| f.cutkosky() == self)
    }
}

impl TryFrom<u8> for Feix {
    type Error = GraspNumberError;
    fn try_from(v: u8) -> Result<Self, Self::Error> {
        Feix::new(v)
    }
}
impl From<Feix> for u8 {
    fn from(v: Feix) -> u8 {
        v.0
    }
}
impl TryFrom<u8> for Cutkosky {
    type Error = GraspNumberError;
    fn try_from(v: u8) -> Result<Self, Self::Error> {
        Cutkosky::new(v)
    }
}
impl From<Cutkosky> for u8 {
    fn from(v: Cutkosky) -> u8 {
        v.0
    }
}

/// Which taxonomy a classifier predicts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Taxonomy {
    #[serde(rename = "feix33")]
    Feix33,
    #[serde(rename = "cutkosky17")]
    Cutkosky17,
}

impl Taxonomy {
    pub fn num_classes(self) -> usize {
        match self {
            Taxonomy::Feix33 => NUM_FEIX,
            Taxonomy::Cutkosky17 => NUM_CUTKOSKY,
        }
    }
    /// Name of the class at a zero-based index.
    pub fn class_name(self, index: usize) -> Option<&'static str> {
        match self {
            Taxonomy::Feix33 => FEIX.get(index).map(|i| i.name),
            Taxonomy::Cutkosky17 => CUTKOSKY_NAMES.get(index).copied(),
        }
    }
    pub fn as_str(self) -> &'static str {
        match self {
            Taxonomy::Feix33 => "feix33",
            Taxonomy::Cutkosky17 => "cutkosky17",
        }
    }
}

/// Folds 33-class scores into 17-class scores by summing each Cutkosky class's members
/// (probabilities in, probabilities out).
pub fn feix_to_cutkosky_scores(feix: &[f32; NUM_FEIX]) -> [f32; NUM_CUTKOSKY] {
    let mut out = [0.0; NUM_CUTKOSKY];
    for (info, p) in FEIX.iter().zip(feix) {
        out[usize::from(info.cutkosky) - 1] += p;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_feix_type_maps_to_exactly_one_cutkosky_class_and_every_class_is_used() {
        for (i, info) in FEIX.iter().enumerate() {
            assert_eq!(usize::from(info.number), i + 1, "table out of order at {}", info.name);
            assert!(Cutkosky::new(info.cutkosky).is_ok(), "{} maps outside 1..=17", info.name);
        }
        let mut hits = [0usize; NUM_CUTKOSKY];
        for c in Cutkosky::all() {
            hits[c.index()] = c.members().count();
        }
        // Each Feix type is counted in exactly one class, so the counts add up to 33.
        assert_eq!(hits.iter().sum::<usize>(), NUM_FEIX);
        assert!(hits.iter().all(|&n| n >= 1), "an unused Cutkosky class: {hits:?}");
        // Feix 1..=16 are Cutkosky's leaves, number for number.
        for n in 1..=16u8 {
            assert_eq!(Feix::new(n).unwrap().cutkosky().number(), n);
        }
        assert_eq!(hits, [1, 1, 1, 1, 3, 3, 1, 1, 3, 2, 3, 1, 2, 3, 1, 5, 1]);
    }

    #[test]
    fn names_are_unique_and_ranges_are_checked() {
        let mut names: Vec<_> = FEIX.iter().map(|i| i.name).collect();
        names.sort_unstable();
        names.dedup();
        assert_eq!(names.len(), NUM_FEIX);
        assert_eq!(Feix::new(20).unwrap().name(), "Writing Tripod");
        assert_eq!(Feix::new(33).unwrap().cutkosky().name(), "Thumb-Index Finger");
        assert!(Feix::new(0).is_err());
        assert!(Feix::new(34).is_err());
        assert!(Cutkosky::new(18).is_err());
        assert_eq!(Feix::from_index(32).unwrap().number(), 33);
        assert!(Feix::from_index(33).is_err());
        assert_eq!(Taxonomy::Cutkosky17.class_name(16), Some("Platform"));
        assert_eq!(Taxonomy::Feix33.class_name(33), None);
        let v: Feix = serde_json::from_str("17").unwrap();
        assert_eq!(v.name(), "Index Finger Extension");
        assert!(serde_json::from_str::<Feix>("40").is_err());
    }

    #[test]
    fn folding_scores_preserves_mass() {
        let mut p = [0.0f32; NUM_FEIX];
        p[16] = 0.5; // Index Finger Extension -> Light Tool
        p[4] = 0.25; // Light Tool
        p[29] = 0.25; // Palmar -> Platform
        let c = feix_to_cutkosky_scores(&p);
        assert_eq!(c[4], 0.75);
        assert_eq!(c[16], 0.25);
        assert!((c.iter().sum::<f32>() - 1.0).abs() < 1e-6);
    }
}
