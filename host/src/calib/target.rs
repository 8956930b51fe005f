//! Calibration targets as sets of planar markers with known corners: the ArUco cube and
//! the flat boards OpenCV users print (an ArUco grid board and a ChArUco board), in
//! OpenCV's board layouts, with the JSON file that describes a board.

use std::collections::HashMap;

use glam::{DVec2, DVec3};
use serde::{Deserialize, Serialize};

use crate::aruco::{ArucoCube, DictionaryName};
use crate::markers::Detection;

/// A flat board, as OpenCV ≥ 4.7 lays it out: the frame's origin at the board's top-left
/// corner (grid: the first marker's top-left corner; ChArUco: the chessboard's outer
/// corner), x right, y down, z into the board. Marker ids run row-major from `first_id`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Board {
    pub format_version: u32,
    pub dictionary: DictionaryName,
    #[serde(flatten)]
    pub layout: BoardLayout,
    #[serde(default)]
    pub first_id: usize,
}

/// The two board kinds (`"kind": "grid"` or `"charuco"`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase")]
pub enum BoardLayout {
    /// OpenCV's `aruco::GridBoard`: `cols x rows` markers of `marker_mm`, `separation_mm`
    /// apart.
    Grid { cols: usize, rows: usize, marker_mm: f64, separation_mm: f64 },
    /// OpenCV's `aruco::CharucoBoard`: `cols x rows` chessboard squares of `square_mm`, the
    /// top-left one black, a marker of `marker_mm` centred in every white square.
    Charuco { cols: usize, rows: usize, square_mm: f64, marker_mm: f64 },
}

/// A board file that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum BoardError {
    #[error("not a valid board file: {0}")]
    Json(#[from] serde_json::Error),
    #[error("field `{field}`: {reason}")]
    Field { field: &'static str, reason: String },
}

impl Board {
    pub fn grid(dictionary: DictionaryName, cols: usize, rows: usize, marker_mm: f64, separation_mm: f64) -> Board {
        Board {
            format_version: 1,
            dictionary,
            layout: BoardLayout::Grid { cols, rows, marker_mm, separation_mm },
            first_id: 0,
        }
    }

    pub fn charuco(dictionary: DictionaryName, cols: usize, rows: usize, square_mm: f64, marker_mm: f64) -> Board {
        Board {
            format_version: 1,
            dictionary,
            layout: BoardLayout::Charuco { cols, rows, square_mm, marker_mm },
            first_id: 0,
        }
    }

    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).unwrap_or_default()
    }

    /// Parses and checks a board file: sizes positive, the marker inside its square, every
    /// id inside the dictionary.
    pub fn from_json(text: &str) -> Result<Board, BoardError> {
        let value: serde_json::Value = serde_json::from_str(text)?;
        let bad = |field: &'static str, reason: String| BoardError::Field { field, reason };
        // serde's `flatten` cannot deny unknown fields itself; a typo must not pass silently.
        const KNOWN: [&str; 10] = [
            "format_version",
            "dictionary",
            "kind",
            "cols",
            "rows",
            "marker_mm",
            "separation_mm",
            "square_mm",
            "first_id",
            "comment",
        ];
        if let Some(unknown) = value.as_object().and_then(|o| o.keys().find(|k| !KNOWN.contains(&k.as_str()))) {
            return Err(BoardError::Field { field: "kind", reason: format!("unknown field `{unknown}`") });
        }
        let board: Board = serde_json::from_value(value)?;
        if board.format_version != 1 {
            return Err(bad("format_version", format!("is {}, expected 1", board.format_version)));
        }
        let positive = |field: &'static str, v: f64| {
            if v.is_finite() && v > 0.0 { Ok(()) } else { Err(bad(field, format!("{v} must be a positive length"))) }
        };
        let (cols, rows) = match board.layout {
            BoardLayout::Grid { cols, rows, marker_mm, separation_mm } => {
                positive("marker_mm", marker_mm)?;
                if !(separation_mm.is_finite() && separation_mm >= 0.0) {
                    return Err(bad("separation_mm", format!("{separation_mm} must be zero or more")));
                }
                (cols, rows)
            }
            BoardLayout::Charuco { cols, rows, square_mm, marker_mm } => {
                positive("square_mm", square_mm)?;
                positive("marker_mm", marker_mm)?;
                if marker_mm >= square_mm {
                    return Err(bad("marker_mm", format!("{marker_mm} must be smaller than square_mm {square_mm}")));
                }
                if cols < 2 || rows < 2 {
                    return Err(bad("cols", "a ChArUco board needs 2 squares or more each way".into()));
                }
                (cols, rows)
            }
        };
        if cols == 0 || rows == 0 {
            return Err(bad("cols", "cols and rows must be positive".into()));
        }
        let dict_len = board.dictionary.dictionary().len();
        let last = board.first_id + board.marker_count();
        if last > dict_len {
            return Err(bad(
                "first_id",
                format!("ids {}..{} do not fit {} ({} markers)", board.first_id, last, board.dictionary, dict_len),
            ));
        }
        Ok(board)
    }

    /// Markers on the board.
    pub fn marker_count(&self) -> usize {
        match self.layout {
            BoardLayout::Grid { cols, rows, .. } => cols * rows,
            BoardLayout::Charuco { cols, rows, .. } => (cols * rows) / 2,
        }
    }

    /// The marker side (mm).
    pub fn marker_mm(&self) -> f64 {
        match self.layout {
            BoardLayout::Grid { marker_mm, .. } | BoardLayout::Charuco { marker_mm, .. } => marker_mm,
        }
    }

    /// The patterned area (mm): grid markers or chessboard squares, without margin.
    pub fn size_mm(&self) -> DVec2 {
        match self.layout {
            BoardLayout::Grid { cols, rows, marker_mm, separation_mm } => DVec2::new(
                cols as f64 * marker_mm + (cols as f64 - 1.0) * separation_mm,
                rows as f64 * marker_mm + (rows as f64 - 1.0) * separation_mm,
            ),
            BoardLayout::Charuco { cols, rows, square_mm, .. } => {
                DVec2::new(cols as f64 * square_mm, rows as f64 * square_mm)
            }
        }
    }

    /// The white quiet zone a print leaves around the pattern (mm): a marker needs one
    /// cell of white around its border to be found.
    pub fn margin_mm(&self) -> f64 {
        let cell = self.marker_mm() / (self.dictionary.dictionary().size + 2) as f64;
        match self.layout {
            BoardLayout::Grid { separation_mm, .. } => separation_mm.max(2.0 * cell),
            BoardLayout::Charuco { square_mm, .. } => 0.25 * square_mm,
        }
    }

    /// Markers as (id, corners in the board frame, z = 0; OpenCV order).
    pub fn markers(&self) -> Vec<(usize, [DVec2; 4])> {
        let square = |x0: f64, y0: f64, m: f64| {
            [DVec2::new(x0, y0), DVec2::new(x0 + m, y0), DVec2::new(x0 + m, y0 + m), DVec2::new(x0, y0 + m)]
        };
        let mut out = Vec::with_capacity(self.marker_count());
        match self.layout {
            BoardLayout::Grid { cols, rows, marker_mm, separation_mm } => {
                for y in 0..rows {
                    for x in 0..cols {
                        let pitch = marker_mm + separation_mm;
                        out.push((self.first_id + out.len(), square(x as f64 * pitch, y as f64 * pitch, marker_mm)));
                    }
                }
            }
            BoardLayout::Charuco { cols, rows, square_mm, marker_mm } => {
                let inset = 0.5 * (square_mm - marker_mm);
                for y in 0..rows {
                    for x in 0..cols {
                        if (x + y) % 2 == 0 {
                            continue; // black square
                        }
                        let (x0, y0) = (x as f64 * square_mm + inset, y as f64 * square_mm + inset);
                        out.push((self.first_id + out.len(), square(x0, y0, marker_mm)));
                    }
                }
            }
        }
        out
    }

    /// Whether the printed board is white at board point `p` (mm, z = 0 plane); outside
    /// the pattern the sheet is white.
    pub fn white_at(&self, p: DVec2) -> bool {
        let dict = self.dictionary.dictionary();
        let cells = (dict.size + 2) as f64;
        let m = self.marker_mm();
        let cell_of = |origin: DVec2, id: usize| -> Option<bool> {
            let a = (p.x - origin.x) / m;
            let b = (p.y - origin.y) / m;
            ((0.0..1.0).contains(&a) && (0.0..1.0).contains(&b))
                .then(|| dict.cell_white(id, (b * cells) as usize, (a * cells) as usize))
        };
        match self.layout {
            BoardLayout::Grid { cols, rows, marker_mm, separation_mm } => {
                let pitch = marker_mm + separation_mm;
                let (x, y) = ((p.x / pitch).floor(), (p.y / pitch).floor());
                if x < 0.0 || y < 0.0 || x >= cols as f64 || y >= rows as f64 {
                    return true;
                }
                let id = self.first_id + y as usize * cols + x as usize;
                cell_of(DVec2::new(x * pitch, y * pitch), id).unwrap_or(true)
            }
            BoardLayout::Charuco { cols, rows, square_mm, marker_mm } => {
                let (x, y) = ((p.x / square_mm).floor(), (p.y / square_mm).floor());
                if x < 0.0 || y < 0.0 || x >= cols as f64 || y >= rows as f64 {
                    return true;
                }
                let (xi, yi) = (x as usize, y as usize);
                if (xi + yi) % 2 == 0 {
                    return false;
                }
                // White squares before this one, row-major: the marker's index.
                let index = (yi * cols + xi) / 2;
                let inset = 0.5 * (square_mm - marker_mm);
                cell_of(DVec2::new(x * square_mm + inset, y * square_mm + inset), self.first_id + index).unwrap_or(true)
            }
        }
    }
}

/// A plane of a target: points `origin + a u + b v` (target frame, mm).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Plane {
    pub origin: DVec3,
    pub u: DVec3,
    pub v: DVec3,
}

impl Plane {
    /// In-plane coordinates of a point on the plane.
    pub fn coords(&self, p: DVec3) -> DVec2 {
        DVec2::new((p - self.origin).dot(self.u), (p - self.origin).dot(self.v))
    }
}

/// A calibration target: markers of one dictionary with their corners in the target's frame,
/// grouped by the plane they lie on.
#[derive(Debug, Clone, PartialEq)]
pub struct Target {
    pub dictionary: DictionaryName,
    pub marker_mm: f64,
    pub planes: Vec<Plane>,
    /// (id, plane index, corners in OpenCV order, mm).
    pub markers: Vec<(usize, usize, [DVec3; 4])>,
    by_id: HashMap<usize, usize>,
}

/// One view's correspondences with a target.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Correspondences {
    pub object_mm: Vec<DVec3>,
    pub image_px: Vec<DVec2>,
    /// The plane of each point.
    pub plane: Vec<usize>,
    /// Ids of the markers used, in order (four points each).
    pub ids: Vec<usize>,
}

impl Target {
    fn new(
        dictionary: DictionaryName,
        marker_mm: f64,
        planes: Vec<Plane>,
        markers: Vec<(usize, usize, [DVec3; 4])>,
    ) -> Target {
        let by_id = markers.iter().enumerate().map(|(i, m)| (m.0, i)).collect();
        Target { dictionary, marker_mm, planes, markers, by_id }
    }

    /// The cube: one plane per face.
    pub fn from_cube(cube: &ArucoCube) -> Target {
        let mut planes = Vec::new();
        let mut face_plane = HashMap::new();
        let mut markers = Vec::with_capacity(cube.markers.len());
        for m in &cube.markers {
            let plane = *face_plane.entry(m.face).or_insert_with(|| {
                let n = m.face.normal();
                let (u, v) = m.face.axes();
                let origin = DVec3::from_array(std::array::from_fn(|k| 0.5 * cube.edge_mm + 0.5 * cube.edge_mm * n[k]));
                planes.push(Plane { origin, u: DVec3::from_array(u), v: DVec3::from_array(v) });
                planes.len() - 1
            });
            markers.push((m.id, plane, m.corners_mm.map(DVec3::from_array)));
        }
        Target::new(cube.dictionary, cube.marker_mm, planes, markers)
    }

    /// A flat board: one plane, z = 0.
    pub fn from_board(board: &Board) -> Target {
        let markers =
            board.markers().into_iter().map(|(id, c)| (id, 0, c.map(|p| DVec3::new(p.x, p.y, 0.0)))).collect();
        Target::new(
            board.dictionary,
            board.marker_mm(),
            vec![Plane { origin: DVec3::ZERO, u: DVec3::X, v: DVec3::Y }],
            markers,
        )
    }

    pub fn marker(&self, id: usize) -> Option<&(usize, usize, [DVec3; 4])> {
        self.by_id.get(&id).map(|&i| &self.markers[i])
    }

    /// The detections of this target's markers as point correspondences (each id once: a
    /// second detection of an id is a misread and both are dropped).
    pub fn correspondences(&self, detections: &[Detection]) -> Correspondences {
        let mut count: HashMap<usize, usize> = HashMap::new();
        for d in detections {
            *count.entry(d.id).or_default() += 1;
        }
        let mut out = Correspondences::default();
        let mut ds: Vec<&Detection> = detections.iter().filter(|d| count[&d.id] == 1).collect();
        ds.sort_by_key(|d| d.id);
        for d in ds {
            let Some(&(id, plane, corners)) = self.marker(d.id) else { continue };
            out.ids.push(id);
            for (corner, px) in corners.iter().zip(&d.corners_px) {
                out.object_mm.push(*corner);
                out.image_px.push(*px);
                out.plane.push(plane);
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn boards_follow_opencv_layouts_and_reject_bad_files() {
        // OpenCV: GridBoard((3, 2), 40, 10) marker 4 starts at (50, 50); CharucoBoard((4, 3),
        // 30, 20): the first marker sits in square (1, 0), inset by 5 mm.
        let g = Board::grid(DictionaryName::Dict4x4_50, 3, 2, 40.0, 10.0);
        let gm = g.markers();
        assert_eq!(gm.len(), 6);
        assert_eq!(gm[4].0, 4);
        assert_eq!(gm[4].1[0], DVec2::new(50.0, 50.0));
        assert_eq!(gm[4].1[2], DVec2::new(90.0, 90.0));
        assert_eq!(g.size_mm(), DVec2::new(140.0, 90.0));
        let c = Board::charuco(DictionaryName::Dict5x5_100, 4, 3, 30.0, 20.0);
        let cm = c.markers();
        assert_eq!(cm.len(), 6);
        assert_eq!(cm[0].1[0], DVec2::new(35.0, 5.0));
        assert_eq!(cm[2].1[0], DVec2::new(5.0, 35.0)); // row 1 starts white
        // Black squares where (x + y) is even; a marker's black border inside a white square.
        assert!(!c.white_at(DVec2::new(15.0, 15.0)));
        assert!(c.white_at(DVec2::new(31.0, 1.0)));
        assert!(!c.white_at(DVec2::new(36.0, 6.0)));
        assert!(!g.white_at(DVec2::new(51.0, 51.0)) && g.white_at(DVec2::new(45.0, 45.0)));
        let back = Board::from_json(&c.to_json()).unwrap();
        assert_eq!(back, c);
        assert!(c.to_json().contains("\"kind\": \"charuco\""));
        let mut bad = c.clone();
        bad.layout = BoardLayout::Charuco { cols: 4, rows: 3, square_mm: 30.0, marker_mm: 31.0 };
        assert!(Board::from_json(&bad.to_json()).unwrap_err().to_string().contains("`marker_mm`"));
        bad = g.clone();
        bad.first_id = 48;
        assert!(Board::from_json(&bad.to_json()).unwrap_err().to_string().contains("`first_id`"));
    }

    #[test]
    fn cube_target_groups_markers_by_face() {
        let cube = ArucoCube::new(DictionaryName::Dict6x6_250, 60.0);
        let t = Target::from_cube(&cube);
        assert_eq!(t.planes.len(), 6);
        for &(_, plane, corners) in &t.markers {
            let p = t.planes[plane];
            let n = p.u.cross(p.v);
            for c in corners {
                assert!((c - p.origin).dot(n).abs() < 1e-9);
            }
        }
    }
}
