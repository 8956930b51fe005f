//! ArUco markers: all of OpenCV's predefined dictionaries (DICT_{4X4,5X5,6X6,7X7}_{50,100,250,1000}
//! and DICT_ARUCO_ORIGINAL, with OpenCV's bits), marker rendering and decoding, and the
//! calibration cube (six faces, four markers each) as a file that calibration reads.
//!
//! Each marker is stored as its rotation-0 bits, row-major, first bit most significant (the
//! order of OpenCV's `Dictionary::getByteListFromBits`). The other rotations are computed
//! the way OpenCV computes them (90° anticlockwise steps); a test checks them against bytes
//! from OpenCV's table.

use serde::{Deserialize, Serialize};

use crate::aruco_tables as tables;

/// A predefined dictionary, named as OpenCV names it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum DictionaryName {
    #[serde(rename = "DICT_4X4_50")]
    Dict4x4_50,
    #[serde(rename = "DICT_4X4_100")]
    Dict4x4_100,
    #[serde(rename = "DICT_4X4_250")]
    Dict4x4_250,
    #[serde(rename = "DICT_4X4_1000")]
    Dict4x4_1000,
    #[serde(rename = "DICT_5X5_50")]
    Dict5x5_50,
    #[serde(rename = "DICT_5X5_100")]
    Dict5x5_100,
    #[serde(rename = "DICT_5X5_250")]
    Dict5x5_250,
    #[serde(rename = "DICT_5X5_1000")]
    Dict5x5_1000,
    #[serde(rename = "DICT_6X6_50")]
    Dict6x6_50,
    #[serde(rename = "DICT_6X6_100")]
    Dict6x6_100,
    #[serde(rename = "DICT_6X6_250")]
    Dict6x6_250,
    #[serde(rename = "DICT_6X6_1000")]
    Dict6x6_1000,
    #[serde(rename = "DICT_7X7_50")]
    Dict7x7_50,
    #[serde(rename = "DICT_7X7_100")]
    Dict7x7_100,
    #[serde(rename = "DICT_7X7_250")]
    Dict7x7_250,
    #[serde(rename = "DICT_7X7_1000")]
    Dict7x7_1000,
    #[serde(rename = "DICT_ARUCO_ORIGINAL")]
    DictArucoOriginal,
}

/// A dictionary name that is not one of OpenCV's predefined ones.
#[derive(Debug, thiserror::Error)]
#[error("unknown ArUco dictionary `{0}` (expected one of OpenCV's names, e.g. DICT_6X6_250; all: {all})", all = DictionaryName::ALL.iter().map(|d| d.as_str()).collect::<Vec<_>>().join(", "))]
pub struct UnknownDictionary(pub String);

impl DictionaryName {
    pub const ALL: [DictionaryName; 17] = [
        DictionaryName::Dict4x4_50,
        DictionaryName::Dict4x4_100,
        DictionaryName::Dict4x4_250,
        DictionaryName::Dict4x4_1000,
        DictionaryName::Dict5x5_50,
        DictionaryName::Dict5x5_100,
        DictionaryName::Dict5x5_250,
        DictionaryName::Dict5x5_1000,
        DictionaryName::Dict6x6_50,
        DictionaryName::Dict6x6_100,
        DictionaryName::Dict6x6_250,
        DictionaryName::Dict6x6_1000,
        DictionaryName::Dict7x7_50,
        DictionaryName::Dict7x7_100,
        DictionaryName::Dict7x7_250,
        DictionaryName::Dict7x7_1000,
        DictionaryName::DictArucoOriginal,
    ];

    /// OpenCV's name, e.g. `DICT_6X6_250`.
    pub fn as_str(self) -> &'static str {
        self.spec().0
    }

    /// (name, bits per side, marker count, OpenCV's maxCorrectionBits, codes).
    fn spec(self) -> (&'static str, usize, usize, u32, &'static [u64]) {
        use DictionaryName::*;
        match self {
            Dict4x4_50 => ("DICT_4X4_50", 4, 50, 1, &tables::DICT_4X4),
            Dict4x4_100 => ("DICT_4X4_100", 4, 100, 1, &tables::DICT_4X4),
            Dict4x4_250 => ("DICT_4X4_250", 4, 250, 1, &tables::DICT_4X4),
            Dict4x4_1000 => ("DICT_4X4_1000", 4, 1000, 0, &tables::DICT_4X4),
            Dict5x5_50 => ("DICT_5X5_50", 5, 50, 3, &tables::DICT_5X5),
            Dict5x5_100 => ("DICT_5X5_100", 5, 100, 3, &tables::DICT_5X5),
            Dict5x5_250 => ("DICT_5X5_250", 5, 250, 2, &tables::DICT_5X5),
            Dict5x5_1000 => ("DICT_5X5_1000", 5, 1000, 2, &tables::DICT_5X5),
            Dict6x6_50 => ("DICT_6X6_50", 6, 50, 6, &tables::DICT_6X6),
            Dict6x6_100 => ("DICT_6X6_100", 6, 100, 5, &tables::DICT_6X6),
            Dict6x6_250 => ("DICT_6X6_250", 6, 250, 5, &tables::DICT_6X6),
            Dict6x6_1000 => ("DICT_6X6_1000", 6, 1000, 4, &tables::DICT_6X6),
            Dict7x7_50 => ("DICT_7X7_50", 7, 50, 9, &tables::DICT_7X7),
            Dict7x7_100 => ("DICT_7X7_100", 7, 100, 8, &tables::DICT_7X7),
            Dict7x7_250 => ("DICT_7X7_250", 7, 250, 8, &tables::DICT_7X7),
            Dict7x7_1000 => ("DICT_7X7_1000", 7, 1000, 6, &tables::DICT_7X7),
            DictArucoOriginal => ("DICT_ARUCO_ORIGINAL", 5, 1024, 0, &tables::DICT_ARUCO_ORIGINAL),
        }
    }

    pub fn dictionary(self) -> Dictionary {
        let (_, size, count, max_correction_bits, codes) = self.spec();
        Dictionary { name: self, size, max_correction_bits, codes: &codes[..count] }
    }
}

impl std::str::FromStr for DictionaryName {
    type Err = UnknownDictionary;

    /// OpenCV's names, case-insensitive, with or without the `DICT_` prefix (`6x6_250`).
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let want = s.trim().to_ascii_uppercase();
        let want = want.strip_prefix("DICT_").unwrap_or(&want);
        DictionaryName::ALL
            .into_iter()
            .find(|d| d.as_str().strip_prefix("DICT_") == Some(want))
            .ok_or_else(|| UnknownDictionary(s.to_string()))
    }
}

impl std::fmt::Display for DictionaryName {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A marker dictionary: `size x size` inner bits per marker.
#[derive(Debug, Clone, Copy)]
pub struct Dictionary {
    pub name: DictionaryName,
    pub size: usize,
    /// OpenCV's maxCorrectionBits for the dictionary; the detector corrects up to a share of
    /// it (OpenCV's errorCorrectionRate).
    pub max_correction_bits: u32,
    codes: &'static [u64],
}

/// Bits of a marker, row-major, `true` = white.
pub type Bits = Vec<bool>;

impl Dictionary {
    pub fn len(&self) -> usize {
        self.codes.len()
    }

    pub fn is_empty(&self) -> bool {
        self.codes.is_empty()
    }

    /// The inner bits of marker `id` (rotation 0), or `None` past the end.
    pub fn bits(&self, id: usize) -> Option<Bits> {
        let code = *self.codes.get(id)?;
        let n = self.size * self.size;
        Some((0..n).map(|i| (code >> (n - 1 - i)) & 1 == 1).collect())
    }

    /// Whether the cell at (`row`, `col`) of marker `id`'s bordered grid (`size + 2` cells a
    /// side) is white, without building the bit vector (the renderer asks per pixel).
    pub fn cell_white(&self, id: usize, row: usize, col: usize) -> bool {
        let n = self.size;
        if row == 0 || col == 0 || row > n || col > n {
            return false;
        }
        let Some(&code) = self.codes.get(id) else { return true };
        let i = (row - 1) * n + col - 1;
        (code >> (n * n - 1 - i)) & 1 == 1
    }

    /// The marker's bits packed as OpenCV packs them for `rotation` (0..4): bytes of 8 bits,
    /// most significant first, the last byte holding the remaining bits in its low end.
    pub fn byte_list(&self, id: usize, rotation: usize) -> Option<Vec<u8>> {
        let mut bits = self.bits(id)?;
        for _ in 0..rotation % 4 {
            bits = rotate_anticlockwise(&bits, self.size);
        }
        let mut bytes = vec![0u8; bits.len().div_ceil(8)];
        for (i, &b) in bits.iter().enumerate() {
            let byte = &mut bytes[i / 8];
            *byte = (*byte << 1) | u8::from(b);
        }
        Some(bytes)
    }

    /// Identifies observed inner bits: `(id, rotation, hamming distance)` of the closest marker
    /// within `max_correction_bits`, where `rotation` is the number of anticlockwise quarter
    /// turns that map the stored marker onto the observation.
    pub fn identify(&self, observed: &[bool]) -> Option<(usize, usize, u32)> {
        self.identify_within(observed, self.max_correction_bits)
    }

    /// [`Dictionary::identify`] correcting at most `max_bits` bits.
    pub fn identify_within(&self, observed: &[bool], max_bits: u32) -> Option<(usize, usize, u32)> {
        let n = self.size * self.size;
        if observed.len() != n {
            return None;
        }
        let mut best: Option<(usize, usize, u32)> = None;
        let mut rot: Bits = observed.to_vec();
        for r in 0..4 {
            let code = rot.iter().fold(0u64, |acc, &b| (acc << 1) | u64::from(b));
            for (id, &c) in self.codes.iter().enumerate() {
                let d = (c ^ code).count_ones();
                if d <= max_bits && best.is_none_or(|(_, _, bd)| d < bd) {
                    // The observation turned r times clockwise is the stored marker, so the
                    // stored marker appears turned r times anticlockwise.
                    best = Some((id, r, d));
                }
            }
            rot = rotate_clockwise(&rot, self.size);
        }
        best
    }

    /// Renders marker `id` with a one-cell black border, `cell_px` pixels per cell, into a
    /// grey image (0 black, 255 white), side `(size + 2) * cell_px`.
    pub fn render(&self, id: usize, cell_px: usize) -> Option<image::GrayImage> {
        self.codes.get(id)?;
        let side = ((self.size + 2) * cell_px) as u32;
        Some(image::GrayImage::from_fn(side, side, |x, y| {
            let white = self.cell_white(id, y as usize / cell_px, x as usize / cell_px);
            image::Luma([if white { 255 } else { 0 }])
        }))
    }
}

/// OpenCV's rotation: new(row, col) = old(col, n - 1 - row).
pub fn rotate_anticlockwise(bits: &[bool], n: usize) -> Bits {
    (0..n * n).map(|i| bits[(i % n) * n + (n - 1 - i / n)]).collect()
}

/// The inverse of [`rotate_anticlockwise`].
pub fn rotate_clockwise(bits: &[bool], n: usize) -> Bits {
    (0..n * n).map(|i| bits[(n - 1 - i % n) * n + i / n]).collect()
}

/// One face of the cube, by its outward normal in the cube frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Face {
    #[serde(rename = "+x")]
    PosX,
    #[serde(rename = "-x")]
    NegX,
    #[serde(rename = "+y")]
    PosY,
    #[serde(rename = "-y")]
    NegY,
    #[serde(rename = "+z")]
    PosZ,
    #[serde(rename = "-z")]
    NegZ,
}

impl Face {
    pub const ALL: [Face; 6] = [Face::PosX, Face::NegX, Face::PosY, Face::NegY, Face::PosZ, Face::NegZ];

    /// Outward normal.
    pub fn normal(self) -> [f64; 3] {
        match self {
            Face::PosX => [1.0, 0.0, 0.0],
            Face::NegX => [-1.0, 0.0, 0.0],
            Face::PosY => [0.0, 1.0, 0.0],
            Face::NegY => [0.0, -1.0, 0.0],
            Face::PosZ => [0.0, 0.0, 1.0],
            Face::NegZ => [0.0, 0.0, -1.0],
        }
    }

    /// In-face axes (right, down) as seen from outside, with right × down = −normal, so a
    /// marker printed on the face reads unmirrored.
    pub fn axes(self) -> ([f64; 3], [f64; 3]) {
        match self {
            Face::PosX => ([0.0, 1.0, 0.0], [0.0, 0.0, -1.0]),
            Face::NegX => ([0.0, -1.0, 0.0], [0.0, 0.0, -1.0]),
            Face::PosY => ([-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]),
            Face::NegY => ([1.0, 0.0, 0.0], [0.0, 0.0, -1.0]),
            Face::PosZ => ([1.0, 0.0, 0.0], [0.0, -1.0, 0.0]),
            Face::NegZ => ([1.0, 0.0, 0.0], [0.0, 1.0, 0.0]),
        }
    }
}

/// A marker on the cube.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CubeMarker {
    pub id: usize,
    pub face: Face,
    /// Corners in the cube frame (mm), OpenCV order: top-left, top-right, bottom-right, bottom-left.
    pub corners_mm: [[f64; 3]; 4],
}

/// The calibration cube of the paper: six faces, four markers on each; the frame sits at one
/// corner of the cube with the cube spanning [0, edge]³.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArucoCube {
    pub format_version: u32,
    pub dictionary: DictionaryName,
    pub edge_mm: f64,
    pub marker_mm: f64,
    pub markers: Vec<CubeMarker>,
}

/// A cube file that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum CubeError {
    #[error("not a valid cube file: {0}")]
    Json(#[from] serde_json::Error),
    #[error("field `{field}`: {reason}")]
    Field { field: String, reason: String },
}

impl ArucoCube {
    /// The default layout: a 2x2 grid of markers of side `0.4 * edge` on each face, ids 0..24
    /// in face order +x, -x, +y, -y, +z, -z and row-major within a face.
    pub fn new(dictionary: DictionaryName, edge_mm: f64) -> Self {
        let marker_mm = 0.4 * edge_mm;
        let mut markers = Vec::with_capacity(24);
        for (f, face) in Face::ALL.into_iter().enumerate() {
            let n = face.normal();
            let (u, v) = face.axes();
            // Face centre.
            let c: [f64; 3] = std::array::from_fn(|k| 0.5 * edge_mm + 0.5 * edge_mm * n[k]);
            for slot in 0..4 {
                let (du, dv) = ((slot % 2) as f64 - 0.5, (slot / 2) as f64 - 0.5);
                let centre: [f64; 3] = std::array::from_fn(|k| c[k] + 0.5 * edge_mm * (du * u[k] + dv * v[k]));
                let h = 0.5 * marker_mm;
                let corner =
                    |su: f64, sv: f64| -> [f64; 3] { std::array::from_fn(|k| centre[k] + h * (su * u[k] + sv * v[k])) };
                markers.push(CubeMarker {
                    id: f * 4 + slot,
                    face,
                    corners_mm: [corner(-1.0, -1.0), corner(1.0, -1.0), corner(1.0, 1.0), corner(-1.0, 1.0)],
                });
            }
        }
        ArucoCube { format_version: 1, dictionary, edge_mm, marker_mm, markers }
    }

    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).unwrap_or_default()
    }

    /// Parses and checks a cube file: ids unique and inside the dictionary, corners on the
    /// cube's surface forming a square of side `marker_mm`.
    pub fn from_json(text: &str) -> Result<Self, CubeError> {
        let cube: ArucoCube = serde_json::from_str(text)?;
        let bad = |field: String, reason: String| CubeError::Field { field, reason };
        if cube.format_version != 1 {
            return Err(bad("format_version".into(), format!("is {}, expected 1", cube.format_version)));
        }
        if !(cube.edge_mm.is_finite() && cube.edge_mm > 0.0) {
            return Err(bad("edge_mm".into(), "must be positive".into()));
        }
        if !(cube.marker_mm > 0.0 && cube.marker_mm < cube.edge_mm) {
            return Err(bad("marker_mm".into(), "must be positive and below edge_mm".into()));
        }
        let dict = cube.dictionary.dictionary();
        let mut seen = std::collections::HashSet::new();
        for (i, m) in cube.markers.iter().enumerate() {
            if m.id >= dict.len() || !seen.insert(m.id) {
                return Err(bad(
                    format!("markers[{i}].id"),
                    format!("{} is duplicated or not in the dictionary", m.id),
                ));
            }
            for k in 0..4 {
                let (a, b) = (m.corners_mm[k], m.corners_mm[(k + 1) % 4]);
                let side = (0..3).map(|j| (a[j] - b[j]).powi(2)).sum::<f64>().sqrt();
                if (side - cube.marker_mm).abs() > 1e-3 * cube.marker_mm.max(1.0) {
                    return Err(bad(format!("markers[{i}].corners_mm"), format!("side {side:.3} mm is not marker_mm")));
                }
            }
        }
        if cube.markers.is_empty() {
            return Err(bad("markers".into(), "is empty".into()));
        }
        Ok(cube)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rotations_and_bytes_match_opencv_tables() {
        // Bytes copied from OpenCV's predefined dictionaries for all four rotations.
        let d4 = DictionaryName::Dict4x4_50.dictionary();
        let expect4: [[[u8; 2]; 4]; 2] =
            [[[181, 50], [235, 72], [76, 173], [18, 215]], [[15, 154], [101, 71], [89, 240], [226, 166]]];
        for (id, rots) in expect4.iter().enumerate() {
            for (r, bytes) in rots.iter().enumerate() {
                assert_eq!(d4.byte_list(id, r).unwrap(), bytes.to_vec(), "4x4 id {id} rot {r}");
            }
        }
        assert_eq!(d4.byte_list(49, 0).unwrap(), vec![80, 19]);
        let d6 = DictionaryName::Dict6x6_250.dictionary();
        let expect6: [[[u8; 5]; 4]; 2] = [
            [[30, 61, 216, 42, 6], [227, 186, 70, 49, 9], [101, 65, 187, 199, 8], [152, 198, 37, 220, 7]],
            [[14, 251, 163, 137, 1], [215, 230, 24, 5, 14], [137, 28, 93, 247, 0], [122, 1, 134, 126, 11]],
        ];
        for (id, rots) in expect6.iter().enumerate() {
            for (r, bytes) in rots.iter().enumerate() {
                assert_eq!(d6.byte_list(id, r).unwrap(), bytes.to_vec(), "6x6 id {id} rot {r}");
            }
        }
        assert_eq!(d6.byte_list(249, 0).unwrap(), vec![112, 61, 56, 166, 0]);
        assert_eq!(d6.byte_list(100, 0).unwrap(), vec![95, 35, 59, 111, 15]);
        assert_eq!(d6.len(), 250);
        assert!(d6.bits(250).is_none());
    }

    #[test]
    fn every_predefined_dictionary_matches_opencv() {
        // (dictionary, id, bytes of rotations 0..4) from opencv-contrib-python 4.10's
        // `getPredefinedDictionary(...).bytesList`.
        let cases: [(DictionaryName, usize, [&[u8]; 4]); 8] = [
            (DictionaryName::Dict4x4_1000, 999, [&[247, 191], &[255, 219], &[253, 239], &[219, 255]]),
            (
                DictionaryName::Dict5x5_1000,
                0,
                [&[162, 217, 94, 0], &[82, 46, 217, 1], &[61, 77, 162, 1], &[205, 186, 37, 0]],
            ),
            (
                DictionaryName::Dict5x5_1000,
                999,
                [&[251, 201, 14, 1], &[206, 59, 153, 1], &[184, 73, 239, 1], &[204, 238, 57, 1]],
            ),
            (
                DictionaryName::Dict6x6_1000,
                999,
                [
                    &[254, 214, 62, 31, 15],
                    &[206, 125, 253, 183, 5],
                    &[255, 135, 198, 183, 15],
                    &[174, 219, 251, 231, 3],
                ],
            ),
            (
                DictionaryName::Dict7x7_1000,
                0,
                [
                    &[221, 92, 108, 165, 202, 10, 1],
                    &[99, 179, 173, 228, 49, 180, 0],
                    &[168, 41, 210, 155, 29, 93, 1],
                    &[22, 198, 19, 218, 230, 227, 0],
                ],
            ),
            (
                DictionaryName::Dict7x7_1000,
                999,
                [
                    &[231, 230, 150, 226, 6, 159, 1],
                    &[195, 108, 74, 190, 250, 124, 0],
                    &[252, 176, 35, 180, 179, 243, 1],
                    &[31, 47, 190, 169, 27, 97, 1],
                ],
            ),
            (
                DictionaryName::DictArucoOriginal,
                0,
                [&[132, 33, 8, 0], &[0, 0, 15, 1], &[8, 66, 16, 1], &[248, 0, 0, 0]],
            ),
            (
                DictionaryName::DictArucoOriginal,
                1023,
                [&[115, 156, 231, 0], &[7, 255, 240, 0], &[115, 156, 231, 0], &[7, 255, 240, 0]],
            ),
        ];
        for (name, id, rots) in cases {
            let d = name.dictionary();
            for (r, bytes) in rots.iter().enumerate() {
                assert_eq!(d.byte_list(id, r).unwrap(), bytes.to_vec(), "{name} id {id} rot {r}");
            }
        }
        // Sizes, counts and OpenCV's maxCorrectionBits; the smaller ones are prefixes.
        let want = [
            (4, 50, 1),
            (4, 100, 1),
            (4, 250, 1),
            (4, 1000, 0),
            (5, 50, 3),
            (5, 100, 3),
            (5, 250, 2),
            (5, 1000, 2),
            (6, 50, 6),
            (6, 100, 5),
            (6, 250, 5),
            (6, 1000, 4),
            (7, 50, 9),
            (7, 100, 8),
            (7, 250, 8),
            (7, 1000, 6),
            (5, 1024, 0),
        ];
        for (name, (size, count, corr)) in DictionaryName::ALL.into_iter().zip(want) {
            let d = name.dictionary();
            assert_eq!((d.size, d.len(), d.max_correction_bits), (size, count, corr), "{name}");
            assert!(d.bits(count).is_none());
            let last = d.bits(count - 1).unwrap();
            assert_eq!(last.len(), size * size);
            assert_eq!(name.as_str().parse::<DictionaryName>().unwrap(), name);
            let json = serde_json::to_string(&name).unwrap();
            assert_eq!(json, format!("\"{}\"", name.as_str()));
        }
        let d250 = DictionaryName::Dict6x6_250.dictionary();
        let d1000 = DictionaryName::Dict6x6_1000.dictionary();
        assert!((0..250).all(|i| d250.bits(i) == d1000.bits(i)));
        assert_eq!("6x6_250".parse::<DictionaryName>().unwrap(), DictionaryName::Dict6x6_250);
        assert_eq!("dict_aruco_original".parse::<DictionaryName>().unwrap(), DictionaryName::DictArucoOriginal);
        let err = "DICT_9X9_50".parse::<DictionaryName>().unwrap_err().to_string();
        assert!(err.contains("DICT_9X9_50") && err.contains("DICT_7X7_1000"), "{err}");
    }

    #[test]
    fn identify_recovers_id_rotation_and_corrects_bits() {
        for name in [DictionaryName::Dict4x4_50, DictionaryName::Dict6x6_250] {
            let d = name.dictionary();
            for id in [0, 7, d.len() - 1] {
                let mut bits = d.bits(id).unwrap();
                for r in 0..4 {
                    assert_eq!(d.identify(&bits), Some((id, r, 0)), "{name:?} {id} rot {r}");
                    bits = rotate_anticlockwise(&bits, d.size);
                }
                let mut flipped = d.bits(id).unwrap();
                flipped[3] = !flipped[3];
                assert_eq!(d.identify(&flipped), Some((id, 0, 1)));
            }
        }
    }

    #[test]
    fn render_has_border_and_bits() {
        let d = DictionaryName::Dict4x4_50.dictionary();
        let img = d.render(0, 10).unwrap();
        assert_eq!(img.dimensions(), (60, 60));
        let bits = d.bits(0).unwrap();
        assert_eq!(img.get_pixel(5, 5)[0], 0);
        assert_eq!(img.get_pixel(55, 30)[0], 0);
        // Cell (1,1) is bit 0 = MSB of 181 = 1 (white).
        assert!(bits[0]);
        assert_eq!(img.get_pixel(15, 15)[0], 255);
        assert_eq!(img.get_pixel(25, 15)[0], if bits[1] { 255 } else { 0 });
    }

    #[test]
    fn cube_layout_is_on_the_surface_and_round_trips() {
        let cube = ArucoCube::new(DictionaryName::Dict6x6_250, 60.0);
        assert_eq!(cube.markers.len(), 24);
        for m in &cube.markers {
            let n = m.face.normal();
            let (u, v) = m.face.axes();
            let cross = [u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0]];
            assert_eq!(cross, [-n[0], -n[1], -n[2]]);
            for c in m.corners_mm {
                assert!(c.iter().all(|&x| (-1e-9..=60.0 + 1e-9).contains(&x)));
                // On the face's plane.
                let k = n.iter().position(|&x| x != 0.0).unwrap();
                assert!((c[k] - if n[k] > 0.0 { 60.0 } else { 0.0 }).abs() < 1e-9);
            }
        }
        let again = ArucoCube::from_json(&cube.to_json()).unwrap();
        assert_eq!(again, cube);
        let bad = cube.to_json().replacen("\"id\": 1,", "\"id\": 0,", 1);
        let e = ArucoCube::from_json(&bad).unwrap_err().to_string();
        assert!(e.contains("markers[1].id"), "{e}");
    }
}
