//! ArUco markers: OpenCV's DICT_4X4_50 and DICT_6X6_250, marker rendering and decoding, and the
//! calibration cube (six faces, four markers each) as a file that calibration reads.
//!
//! Each marker is stored as its rotation-0 bits, row-major, first bit most significant (the
//! order of OpenCV's `Dictionary::getByteListFromBits`). The other rotations are computed
//! the way OpenCV computes them (90° anticlockwise steps); a test checks them against bytes
//! from OpenCV's table.

use serde::{Deserialize, Serialize};

/// A predefined dictionary.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum DictionaryName {
    #[serde(rename = "DICT_4X4_50")]
    Dict4x4_50,
    #[serde(rename = "DICT_6X6_250")]
    Dict6x6_250,
}

/// A marker dictionary: `size x size` inner bits per marker.
#[derive(Debug, Clone, Copy)]
pub struct Dictionary {
    pub name: DictionaryName,
    pub size: usize,
    /// Minimum Hamming distance of the dictionary (OpenCV's maxCorrectionBits is derived from it).
    pub max_correction_bits: u32,
    codes: &'static [u64],
}

const DICT_4X4_50_CODES: [u64; 50] = [
    0xb532, 0x0f9a, 0x332d, 0x9946, 0x549e, 0x79cd, 0x9e2e, 0xc4f2, 0xfeda, 0xcf56, 0xf991, 0x11a7, 0x0eb7, 0x2a0f,
    0x24b1, 0x263e, 0x4665, 0x6600, 0x6c5e, 0x76af, 0x868b, 0xb02b, 0xccd5, 0xdd82, 0xfe47, 0x9471, 0xace4, 0xa554,
    0x2123, 0x346f, 0x4415, 0x57b2, 0x9ecf, 0xf0cb, 0x08ae, 0x0929, 0x1875, 0x04ff, 0x0df6, 0x1c5a, 0x1718, 0x2a28,
    0x328c, 0x38b2, 0x24e8, 0x2eeb, 0x2d3f, 0x4b64, 0x502e, 0x5013,
];

const DICT_6X6_250_CODES: [u64; 250] = [
    0x1e3dd82a6,
    0x0efba3891,
    0x15907eacd,
    0xc91b3069e,
    0xd607d6e15,
    0xd8e8e0e68,
    0x4268b41f5,
    0x88a50f29a,
    0x307d524fd,
    0x3c2f34b3c,
    0x45dfc74e3,
    0x48d85b257,
    0x710558fc6,
    0x86dcfad07,
    0x8d72a93f6,
    0xa2b89dcde,
    0x09fd1e9c4,
    0x154dbd18f,
    0x300a310e2,
    0x4807efafd,
    0x56df11db6,
    0x66883274c,
    0x76e8cb781,
    0x9a53d9cf3,
    0xa9cb84024,
    0xc67549490,
    0xc1d288941,
    0xe7480852b,
    0xea2fca848,
    0xe963b77b1,
    0xfa36652af,
    0x065bff7bd,
    0x0541d72d6,
    0x0cf7246a2,
    0x1338a39eb,
    0x15a893e74,
    0x3a417ee9e,
    0x4f11e26c0,
    0x530db6d20,
    0x589bfae34,
    0x6409e8a0b,
    0x60537a891,
    0x6159069ba,
    0x6bff78d7b,
    0x70ad96a4f,
    0x75846f71a,
    0x7a95192fc,
    0x8609760aa,
    0x8a2d44c3f,
    0x93eb78b14,
    0x988da84d4,
    0x9ede2b3c8,
    0xa529e07b8,
    0xb593b855f,
    0xb7f8e426f,
    0xbc205225e,
    0xc04487765,
    0xc4c324259,
    0xc5a91bd8d,
    0xce73e6b2c,
    0xcd0ca6272,
    0xc9435d44d,
    0xcfbe80f34,
    0xe57d15877,
    0xefc6858e9,
    0xf77ef3772,
    0x2ce43f254,
    0x2bdcff4b3,
    0x37c7ddbda,
    0xa1a254e0f,
    0xa982c1bb5,
    0xd81b49b08,
    0x035829f86,
    0x07c4095fc,
    0x0fe26617b,
    0x144836441,
    0x10ad5ffb7,
    0x12829553f,
    0x16e13184c,
    0x187a496b0,
    0x1ae886112,
    0x1913ae0a1,
    0x1b67b5a17,
    0x25dc95f0b,
    0x288961f76,
    0x3354146aa,
    0x31c16c1f7,
    0x33cb18c66,
    0x3ecfe490f,
    0x464518a3f,
    0x44ba70b67,
    0x419c623e8,
    0x48d1914a1,
    0x54f499f6d,
    0x575a9c813,
    0x558355b2c,
    0x57b77610f,
    0x5c3436fe4,
    0x5c48fc77e,
    0x5e6eef402,
    0x5f233b6ff,
    0x5b742a632,
    0x650fa33ae,
    0x65d3175cc,
    0x6a9c245ae,
    0x69c5f3042,
    0x69d2484ea,
    0x7479e2de6,
    0x72cf23eab,
    0x77b1dc414,
    0x7e0c07217,
    0x7a6970647,
    0x78b2d8707,
    0x79c585794,
    0x866f59fc6,
    0x82f6727f5,
    0x854e2f414,
    0x9a1185934,
    0x9c7160c97,
    0x9dd194fd8,
    0xa21e12e38,
    0xae701c82c,
    0xad01219c1,
    0xb0351f9ee,
    0xb64ad80d4,
    0xb537314b4,
    0xbeaac7e3b,
    0xbb683dbcf,
    0xc672f72c1,
    0xc1e74dbab,
    0xcb55ee59d,
    0xcba053724,
    0xd0090fcf1,
    0xd06c3ad54,
    0xd3f120574,
    0xe6e33b1a7,
    0xe3533ea4a,
    0xe8068eb14,
    0xec07c0597,
    0xeaf3803da,
    0xf63b27d88,
    0xf30798379,
    0xfe4bba9b9,
    0xaba57d86b,
    0xc0d1625ab,
    0x13ce7bae7,
    0x4e81fd617,
    0x56e076320,
    0x6a708a540,
    0x72a898a18,
    0x815d42f80,
    0xcf4cc3d5f,
    0xd6bb65864,
    0xecd313a31,
    0xf521f5207,
    0xf91fa5df7,
    0x0024f47a7,
    0x00084d882,
    0x043cc2f29,
    0x047b50211,
    0x067ae4c1d,
    0x00aa968a3,
    0x04d138e94,
    0x0510a80da,
    0x0140b0007,
    0x019d9cee1,
    0x081057e3b,
    0x086b97b66,
    0x0ee8b860a,
    0x0b6c76b9b,
    0x0fdcb98cb,
    0x0fcacf3a0,
    0x14249fd98,
    0x1407201fd,
    0x150910d57,
    0x135cd7307,
    0x11479abb6,
    0x1cb9a9238,
    0x1cdd07766,
    0x1f2e7c24b,
    0x196642477,
    0x1957d4c84,
    0x1fa8f4f04,
    0x1b8246ed8,
    0x1baee10fe,
    0x22a4b63ca,
    0x22bf9012f,
    0x232c15b40,
    0x255aa966c,
    0x27a5afa97,
    0x25f40e425,
    0x286655cde,
    0x2c427e0e0,
    0x2ab97cbd0,
    0x2946e1d23,
    0x2da628410,
    0x2bfb209a6,
    0x368cd66bc,
    0x3487777c7,
    0x34ddeb840,
    0x3791f76f1,
    0x3a228e175,
    0x3e13bd408,
    0x3c9843ca2,
    0x39589d179,
    0x3974daeeb,
    0x3f6dbc731,
    0x3d6bc050c,
    0x39ab27497,
    0x46024e25e,
    0x4682ba0bc,
    0x42e9cd5ae,
    0x44c9b7b3f,
    0x40c7d41e9,
    0x46d2b4cce,
    0x43195356b,
    0x4122e6dd9,
    0x4753a59ab,
    0x4e1ef1e08,
    0x4e4ac0960,
    0x4e5faa06f,
    0x4a8d32943,
    0x491594b39,
    0x4d4ddb621,
    0x4ba761e81,
    0x49d483d8e,
    0x56290ef6c,
    0x537ed5ffc,
    0x55f5a7afa,
    0x55d5ea64f,
    0x581bab1da,
    0x5ebe926dd,
    0x5f10f99b5,
    0x5d1edfa5c,
    0x5f718df02,
    0x5de11e468,
    0x6033bb247,
    0x64581afe1,
    0x63c8dda76,
    0x61da3d8fd,
    0x6e3a22afa,
    0x6e6105b71,
    0x6a89a9e8c,
    0x6a97224f5,
    0x6b12c3801,
    0x6b684b22a,
    0x6f94c1579,
    0x6da6fea0d,
    0x6feaca457,
    0x703d38a60,
];

impl DictionaryName {
    pub fn dictionary(self) -> Dictionary {
        match self {
            DictionaryName::Dict4x4_50 => {
                Dictionary { name: self, size: 4, max_correction_bits: 1, codes: &DICT_4X4_50_CODES }
            }
            DictionaryName::Dict6x6_250 => {
                Dictionary { name: self, size: 6, max_correction_bits: 5, codes: &DICT_6X6_250_CODES }
            }
        }
    }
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
                if d <= self.max_correction_bits && best.is_none_or(|(_, _, bd)| d < bd) {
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
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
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
