//! Printable targets as SVG at 1:1 physical size (millimetre user units): the cube's net with
//! cut and fold lines and small marker ids, and the flat boards; every sheet carries a
//! 100 mm ruler so that the printed scale can be checked.

use std::fmt::Write;

use glam::{DVec2, DVec3};

use super::target::{Board, BoardLayout};
use crate::aruco::{ArucoCube, Face};

/// Length of the check ruler (mm).
pub const RULER_MM: f64 = 100.0;

struct Svg {
    body: String,
}

impl Svg {
    fn new() -> Svg {
        Svg { body: String::new() }
    }

    fn rect(&mut self, min: DVec2, max: DVec2, fill: &str) {
        let _ = writeln!(
            self.body,
            r#"<rect x="{:.4}" y="{:.4}" width="{:.4}" height="{:.4}" fill="{fill}"/>"#,
            min.x,
            min.y,
            max.x - min.x,
            max.y - min.y
        );
    }

    fn line(&mut self, a: DVec2, b: DVec2, style: &str) {
        let _ =
            writeln!(self.body, r#"<line x1="{:.4}" y1="{:.4}" x2="{:.4}" y2="{:.4}" {style}/>"#, a.x, a.y, b.x, b.y);
    }

    fn text(&mut self, at: DVec2, size_mm: f64, fill: &str, anchor: &str, text: &str) {
        let _ = writeln!(
            self.body,
            r#"<text x="{:.3}" y="{:.3}" font-family="sans-serif" font-size="{size_mm:.2}" fill="{fill}" text-anchor="{anchor}" dominant-baseline="middle">{}</text>"#,
            at.x,
            at.y,
            escape(text)
        );
    }

    /// A ruler of `RULER_MM` with a tick every 10 mm, its left end at `at`.
    fn ruler(&mut self, at: DVec2) {
        let thick = r#"stroke="black" stroke-width="0.3""#;
        self.line(at, at + DVec2::new(RULER_MM, 0.0), thick);
        for i in 0..=10 {
            let x = at.x + 10.0 * i as f64;
            let h = if i % 5 == 0 { 4.0 } else { 2.5 };
            self.line(DVec2::new(x, at.y), DVec2::new(x, at.y - h), thick);
        }
        self.text(
            at + DVec2::new(RULER_MM + 4.0, -1.5),
            3.0,
            "black",
            "start",
            "100 mm: print at 100 % (no fit to page) and check this bar",
        );
    }

    fn finish(self, width_mm: f64, height_mm: f64, title: &str) -> String {
        format!(
            "<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n\
             <svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{width_mm:.3}mm\" height=\"{height_mm:.3}mm\" \
             viewBox=\"0 0 {width_mm:.3} {height_mm:.3}\">\n<title>{}</title>\n\
             <rect x=\"0\" y=\"0\" width=\"{width_mm:.3}\" height=\"{height_mm:.3}\" fill=\"white\"/>\n{}</svg>\n",
            escape(title),
            self.body
        )
    }
}

fn escape(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;")
}

/// Draws one marker's black cells: `cell(a, b)` maps marker coordinates (0..1 along its
/// top edge, 0..1 down its left edge) to sheet millimetres; runs of black cells in a row
/// become one rectangle, so no hairline seams show between them.
fn marker_cells(svg: &mut Svg, dict: &crate::aruco::Dictionary, id: usize, cell: &dyn Fn(f64, f64) -> DVec2) {
    let cells = dict.size + 2;
    let n = cells as f64;
    for row in 0..cells {
        let mut col = 0;
        while col < cells {
            if dict.cell_white(id, row, col) {
                col += 1;
                continue;
            }
            let start = col;
            while col < cells && !dict.cell_white(id, row, col) {
                col += 1;
            }
            let corners = [
                cell(start as f64 / n, row as f64 / n),
                cell(col as f64 / n, (row + 1) as f64 / n),
                cell(start as f64 / n, (row + 1) as f64 / n),
                cell(col as f64 / n, row as f64 / n),
            ];
            let min = corners.iter().fold(DVec2::splat(f64::INFINITY), |m, c| m.min(*c));
            let max = corners.iter().fold(DVec2::splat(f64::NEG_INFINITY), |m, c| m.max(*c));
            svg.rect(min, max, "black");
        }
    }
}

/// The cube's net: a cross of six faces around the +z face, seen from outside (folding it
/// with the print outward gives the cube of `cube.json`), 1:1.
pub fn cube_svg(cube: &ArucoCube) -> String {
    let e = cube.edge_mm;
    let margin = 12.0;
    let front = Face::PosZ;
    let n_f = DVec3::from_array(front.normal());
    let (u, v) = front.axes();
    let (u_f, v_f) = (DVec3::from_array(u), DVec3::from_array(v));
    // The front face's corner where its right/down coordinates are both zero.
    let centre = DVec3::splat(0.5 * e) + n_f * 0.5 * e;
    let o_f = centre - (u_f + v_f) * 0.5 * e;
    // Unfolding about the shared edges: a point's sheet position from its distance along the
    // front's axes and its depth behind the front plane (a rigid unfolding keeps the outside
    // faces unmirrored).
    let net = |p: DVec3, face: Face| -> DVec2 {
        let s = (p - o_f).dot(u_f);
        let t = (p - o_f).dot(v_f);
        let d = (o_f - p).dot(n_f);
        let n = DVec3::from_array(face.normal());
        let q = if n == n_f {
            DVec2::new(s, t)
        } else if n == -n_f {
            DVec2::new(3.0 * e - s, t)
        } else if n == u_f {
            DVec2::new(e + d, t)
        } else if n == -u_f {
            DVec2::new(-d, t)
        } else if n == v_f {
            DVec2::new(s, e + d)
        } else {
            DVec2::new(s, -d)
        };
        // The net spans x in [-e, 3e], y in [-e, 2e].
        q + DVec2::new(e + margin, e + margin)
    };
    let mut svg = Svg::new();
    let dict = cube.dictionary.dictionary();
    // Face squares, for the outline and the fold lines.
    let mut squares = Vec::new();
    for face in Face::ALL {
        let n = DVec3::from_array(face.normal());
        let (a, b) = face.axes();
        let (a, b) = (DVec3::from_array(a), DVec3::from_array(b));
        let c = DVec3::splat(0.5 * e) + n * 0.5 * e;
        let pts = [c - (a + b) * 0.5 * e, c + (a - b) * 0.5 * e, c + (a + b) * 0.5 * e, c - (a - b) * 0.5 * e];
        let q = pts.map(|p| net(p, face));
        let min = q.iter().fold(DVec2::splat(f64::INFINITY), |m, c| m.min(*c));
        squares.push((face, min, min + DVec2::splat(e), net(c, face)));
    }
    for m in &cube.markers {
        let c = m.corners_mm.map(DVec3::from_array);
        let cell = |a: f64, b: f64| net(c[0] + (c[1] - c[0]) * a + (c[3] - c[0]) * b, m.face);
        marker_cells(&mut svg, &dict, m.id, &cell);
        let marker_centre = cell(0.5, 0.5);
        let face_centre = squares.iter().find(|s| s.0 == m.face).map_or(marker_centre, |s| s.3);
        // The id in the white gap between the face's markers, light so that it never reads
        // as part of a marker.
        let dy = (marker_centre.y - face_centre.y).signum();
        let at = DVec2::new(marker_centre.x, face_centre.y + dy * 0.025 * e);
        svg.text(at, 0.03 * e, "#c8c8c8", "middle", &m.id.to_string());
    }
    // Cut along the net's outline (edges that belong to one square only), fold along the rest.
    let mut edges: Vec<(DVec2, DVec2)> = Vec::new();
    for &(_, min, max, _) in &squares {
        let q = [min, DVec2::new(max.x, min.y), max, DVec2::new(min.x, max.y)];
        for i in 0..4 {
            edges.push((q[i], q[(i + 1) % 4]));
        }
    }
    let same = |a: &(DVec2, DVec2), b: &(DVec2, DVec2)| {
        ((a.0 - b.0).length() < 1e-6 && (a.1 - b.1).length() < 1e-6)
            || ((a.0 - b.1).length() < 1e-6 && (a.1 - b.0).length() < 1e-6)
    };
    for (i, edge) in edges.iter().enumerate() {
        let shared = edges.iter().enumerate().any(|(j, other)| j != i && same(edge, other));
        if shared {
            if edges.iter().position(|o| same(edge, o)) == Some(i) {
                svg.line(edge.0, edge.1, r##"stroke="#808080" stroke-width="0.2" stroke-dasharray="2,1.5""##);
            }
        } else {
            svg.line(edge.0, edge.1, r#"stroke="black" stroke-width="0.2""#);
        }
    }
    let width = 4.0 * e + 2.0 * margin;
    let ruler_y = 3.0 * e + margin + 10.0;
    svg.ruler(DVec2::new(margin, ruler_y));
    let caption = format!(
        "ArUco cube, {} edge {} mm, markers {} mm, ids {}-{}: cut on solid lines, fold on dashed lines, print side out",
        cube.dictionary,
        cube.edge_mm,
        cube.marker_mm,
        cube.markers.iter().map(|m| m.id).min().unwrap_or(0),
        cube.markers.iter().map(|m| m.id).max().unwrap_or(0)
    );
    svg.text(DVec2::new(margin, ruler_y + 6.0), 3.0, "black", "start", &caption);
    svg.finish(width.max(RULER_MM + 2.0 * margin + 110.0), ruler_y + 12.0, &caption)
}

/// A flat board, 1:1, with its white margin, a caption and the ruler.
pub fn board_svg(board: &Board) -> String {
    let dict = board.dictionary.dictionary();
    let margin = board.margin_mm().max(8.0);
    let size = board.size_mm();
    let origin = DVec2::splat(margin);
    let mut svg = Svg::new();
    if let BoardLayout::Charuco { cols, rows, square_mm, .. } = board.layout {
        for y in 0..rows {
            for x in 0..cols {
                if (x + y) % 2 == 0 {
                    let min = origin + DVec2::new(x as f64, y as f64) * square_mm;
                    svg.rect(min, min + DVec2::splat(square_mm), "black");
                }
            }
        }
    }
    for (id, corners) in board.markers() {
        let c = corners.map(|p| origin + p);
        let cell = |a: f64, b: f64| c[0] + (c[1] - c[0]) * a + (c[3] - c[0]) * b;
        marker_cells(&mut svg, &dict, id, &cell);
    }
    let ruler_y = margin + size.y + margin + 8.0;
    svg.ruler(DVec2::new(margin, ruler_y));
    let layout = match board.layout {
        BoardLayout::Grid { cols, rows, marker_mm, separation_mm } => {
            format!("ArUco grid {cols}x{rows}, markers {marker_mm} mm, separation {separation_mm} mm")
        }
        BoardLayout::Charuco { cols, rows, square_mm, marker_mm } => {
            format!("ChArUco {cols}x{rows} squares of {square_mm} mm, markers {marker_mm} mm")
        }
    };
    let caption = format!(
        "{layout}, {}, ids {}-{}; origin top-left, x right, y down",
        board.dictionary,
        board.first_id,
        board.first_id + board.marker_count().saturating_sub(1)
    );
    svg.text(DVec2::new(margin, ruler_y + 6.0), 3.0, "black", "start", &caption);
    let width = (size.x + 2.0 * margin).max(RULER_MM + 2.0 * margin + 110.0);
    svg.finish(width, ruler_y + 12.0, &caption)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::aruco::DictionaryName;

    /// The ruler's tick positions in the SVG's own millimetres.
    fn ruler_ticks(svg: &str) -> Vec<f64> {
        svg.lines()
            .filter(|l| l.starts_with("<line") && l.contains("stroke-width=\"0.3\""))
            .filter_map(|l| {
                let x1 = l.split("x1=\"").nth(1)?.split('"').next()?.parse::<f64>().ok()?;
                let x2 = l.split("x2=\"").nth(1)?.split('"').next()?.parse::<f64>().ok()?;
                (x1 == x2).then_some(x1)
            })
            .collect()
    }

    #[test]
    fn sheets_are_one_to_one_with_an_exact_ruler() {
        let cube = ArucoCube::new(DictionaryName::Dict6x6_250, 60.0);
        let svg = cube_svg(&cube);
        assert!(svg.contains("viewBox=\"0 0 "), "{}", &svg[..200]);
        // Width in mm equals the viewBox width: one user unit is one millimetre.
        let w_mm: f64 = svg.split("width=\"").nth(1).unwrap().split("mm").next().unwrap().parse().unwrap();
        let vb_w: f64 = svg.split("viewBox=\"0 0 ").nth(1).unwrap().split(' ').next().unwrap().parse().unwrap();
        assert!((w_mm - vb_w).abs() < 1e-9);
        let ticks = ruler_ticks(&svg);
        assert_eq!(ticks.len(), 11);
        assert!((ticks[10] - ticks[0] - RULER_MM).abs() < 1e-9);
        // Six faces: 14 outline edges of the cross cut, 5 folds.
        assert_eq!(svg.matches("stroke-dasharray").count(), 5);
        assert_eq!(svg.lines().filter(|l| l.contains(r#"stroke="black" stroke-width="0.2""#)).count(), 14);
        for id in 0..24 {
            assert!(svg.contains(&format!(">{id}</text>")), "id {id}");
        }
        let board = Board::charuco(DictionaryName::Dict5x5_100, 7, 5, 30.0, 22.0);
        let svg = board_svg(&board);
        assert_eq!(ruler_ticks(&svg).len(), 11);
        assert!(svg.contains("ChArUco 7x5"));
    }
}
