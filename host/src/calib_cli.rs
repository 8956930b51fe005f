//! The calibration commands: `aruco detect|pose`, `cube pose|new|print|bench`,
//! `board new|print`, `calib intrinsics|rig|bench`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{Context, Result};
use clap::Subcommand;
use egograsp_host::aruco::{ArucoCube, DictionaryName};
use egograsp_host::calib::cube::{CubeParams, cube_pose};
use egograsp_host::calib::intrinsics::{self, DistortionModel, IntrinsicsCalibration, IntrinsicsOptions};
use egograsp_host::calib::pose::{MarkerPose, marker_poses};
use egograsp_host::calib::rig::{RigCamera, RigFrameInput, RigOptions, solve_rig};
use egograsp_host::calib::synthetic::{self, TargetSpec};
use egograsp_host::calib::target::{Board, Target};
use egograsp_host::calib::{IntrinsicsFile, overlay, print};
use egograsp_host::camera::Intrinsics;
use egograsp_host::markers::{Detection, DetectorParams, detect};
use serde_json::json;

#[derive(Subcommand)]
pub enum ArucoCommand {
    /// Find markers: ids and corners (pixel centres at integers; OpenCV's corner order:
    /// the marker's top-left, top-right, bottom-right, bottom-left).
    Detect {
        image: PathBuf,
        /// OpenCV's dictionary name, e.g. DICT_6X6_250 (also 6x6_250).
        #[arg(long, default_value = "DICT_6X6_250")]
        dict: String,
        /// The camera's K.json: edges are straightened through its distortion.
        #[arg(long)]
        intrinsics: Option<PathBuf>,
        #[arg(long)]
        json: bool,
        /// Write the image with outlines, ids and corner 0 (red).
        #[arg(long)]
        overlay: Option<PathBuf>,
    },
    /// Per-marker pose (camera_from_marker, IPPE's two solutions, the better first), in
    /// OpenCV's IPPE_SQUARE frame: origin at the centre, x right, y up, z out of the marker.
    Pose {
        image: PathBuf,
        #[arg(long)]
        intrinsics: PathBuf,
        /// Side of the black square (mm).
        #[arg(long)]
        marker_mm: f64,
        #[arg(long, default_value = "DICT_6X6_250")]
        dict: String,
        #[arg(long)]
        json: bool,
    },
}

#[derive(Subcommand)]
pub enum CubeCommand {
    /// camera_from_cube from every visible marker (both IPPE solutions vote, LM refines).
    Pose {
        image: PathBuf,
        #[arg(long)]
        intrinsics: PathBuf,
        #[arg(long)]
        cube: PathBuf,
        #[arg(long)]
        json: bool,
        /// Write the image with the markers, the cube's edges and its axes.
        #[arg(long)]
        overlay: Option<PathBuf>,
    },
    /// Accuracy and speed on synthetic rig frames (three views each, σ 2 noise): corner
    /// error, detection rate, wrong ids, cube pose error, time per frame (one thread).
    Bench {
        #[arg(long, default_value_t = 20)]
        frames: usize,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        #[arg(long, default_value = "1280x720", value_parser = crate::parse_size)]
        size: (u32, u32),
        /// Marker-free pairs (realistic style) searched for false ids.
        #[arg(long, default_value_t = 50)]
        clutter: usize,
        /// Photographs and textures for the clutter frames (docs/backgrounds.md).
        #[arg(long)]
        backgrounds: Option<PathBuf>,
        #[arg(long)]
        json: bool,
    },
    /// The cube's net as SVG at 1:1 (cut and fold lines, marker ids, a 100 mm check ruler).
    Print {
        #[arg(long)]
        cube: PathBuf,
        #[arg(long)]
        out: PathBuf,
    },
    /// Write a cube file: 2x2 markers per face, ids 0..24, marker side 0.4 of the edge.
    New {
        #[arg(long, default_value = "DICT_6X6_250")]
        dict: String,
        #[arg(long)]
        edge_mm: f64,
        #[arg(long)]
        out: PathBuf,
    },
}

fn dictionary(name: &str) -> Result<DictionaryName> {
    Ok(name.parse::<DictionaryName>()?)
}

fn read_image(path: &Path) -> Result<image::RgbImage> {
    let img = image::open(path).with_context(|| format!("{}: cannot read the image", path.display()))?;
    Ok(img.to_rgb8())
}

fn read_cube(path: &Path) -> Result<ArucoCube> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("{}: cannot read the cube file", path.display()))?;
    ArucoCube::from_json(&text).with_context(|| format!("{}: bad cube file", path.display()))
}

fn gray(rgb: &image::RgbImage) -> image::GrayImage {
    image::DynamicImage::ImageRgb8(rgb.clone()).to_luma8()
}

fn write_overlay(path: &Path, img: &image::RgbImage) -> Result<()> {
    img.save(path).with_context(|| format!("{}: cannot write the overlay", path.display()))
}

fn corners_json(d: &Detection) -> serde_json::Value {
    json!(d.corners_px.iter().map(|c| [c.x, c.y]).collect::<Vec<_>>())
}

fn pose_json(p: &MarkerPose) -> serde_json::Value {
    json!({
        "R": p.camera_from_marker.rotation_rows(),
        "t_mm": p.camera_from_marker.translation_mm.to_array(),
        "reproj_px": p.reproj_px,
    })
}

fn detections(rgb: &image::RgbImage, dict: DictionaryName, k: Option<&Intrinsics>) -> Vec<Detection> {
    detect(&gray(rgb), &dict.dictionary(), k, &DetectorParams::default())
}

pub fn aruco(command: ArucoCommand) -> Result<()> {
    match command {
        ArucoCommand::Detect { image, dict, intrinsics, json, overlay: overlay_out } => {
            let dict = dictionary(&dict)?;
            let k = intrinsics.as_deref().map(IntrinsicsFile::read).transpose()?;
            let mut rgb = read_image(&image)?;
            let found = detections(&rgb, dict, k.as_ref());
            if json {
                let list: Vec<_> = found.iter().map(|d| json!({"id": d.id, "corners": corners_json(d)})).collect();
                println!("{}", serde_json::to_string(&list)?);
            } else {
                println!("{}: {} marker(s) of {dict}", image.display(), found.len());
                if !found.is_empty() {
                    println!(
                        "{:>5}  {:>18}  {:>18}  {:>18}  {:>18}",
                        "id", "top-left", "top-right", "bottom-right", "bottom-left"
                    );
                }
                for d in &found {
                    let c: Vec<String> = d.corners_px.iter().map(|p| format!("({:.2}, {:.2})", p.x, p.y)).collect();
                    println!("{:>5}  {:>18}  {:>18}  {:>18}  {:>18}", d.id, c[0], c[1], c[2], c[3]);
                }
            }
            if let Some(out) = overlay_out {
                overlay::draw_detections(&mut rgb, &found);
                write_overlay(&out, &rgb)?;
            }
        }
        ArucoCommand::Pose { image, intrinsics, marker_mm, dict, json } => {
            if !(marker_mm.is_finite() && marker_mm > 0.0) {
                anyhow::bail!("--marker-mm {marker_mm}: must be a positive side in millimetres");
            }
            let dict = dictionary(&dict)?;
            let k = IntrinsicsFile::read(&intrinsics)?;
            let rgb = read_image(&image)?;
            let found = detections(&rgb, dict, Some(&k));
            let mut out = Vec::new();
            for d in &found {
                match marker_poses(&k, &d.corners_px, marker_mm) {
                    Some([best, other]) => {
                        let mut v = pose_json(&best);
                        v["id"] = json!(d.id);
                        v["alternative"] = pose_json(&other);
                        out.push(v);
                    }
                    None => out.push(json!({"id": d.id, "degenerate": true})),
                }
            }
            if json {
                println!("{}", serde_json::to_string(&out)?);
            } else {
                println!("{}: {} marker(s) of {dict}", image.display(), found.len());
                for v in &out {
                    if v.get("degenerate").is_some() {
                        println!("{:>5}  degenerate (edge-on or too small): no pose", v["id"]);
                        continue;
                    }
                    let t = &v["t_mm"];
                    println!(
                        "{:>5}  t_mm ({:.1}, {:.1}, {:.1})  reproj {:.3} px  (other solution {:.3} px)",
                        v["id"],
                        t[0].as_f64().unwrap_or(f64::NAN),
                        t[1].as_f64().unwrap_or(f64::NAN),
                        t[2].as_f64().unwrap_or(f64::NAN),
                        v["reproj_px"].as_f64().unwrap_or(f64::NAN),
                        v["alternative"]["reproj_px"].as_f64().unwrap_or(f64::NAN),
                    );
                }
            }
        }
    }
    Ok(())
}

pub fn cube(command: CubeCommand) -> Result<()> {
    match command {
        CubeCommand::Pose { image, intrinsics, cube, json, overlay: overlay_out } => {
            let k = IntrinsicsFile::read(&intrinsics)?;
            let cube_file = read_cube(&cube)?;
            let mut rgb = read_image(&image)?;
            let found = detections(&rgb, cube_file.dictionary, Some(&k));
            let result = cube_pose(&k, &cube_file, &found, &CubeParams::default());
            let value = match &result {
                Ok(p) => json!({
                    "found": true,
                    "R": p.camera_from_cube.rotation_rows(),
                    "t_mm": p.camera_from_cube.translation_mm.to_array(),
                    "reproj_px": p.reproj_px,
                    "inliers": p.inlier_ids.len(),
                    "inlier_ids": p.inlier_ids,
                    "outlier_ids": p.outlier_ids,
                }),
                Err(e) => json!({"found": false, "reason": e.to_string(), "markers_detected": found.len()}),
            };
            if json {
                println!("{}", serde_json::to_string(&value)?);
            } else {
                match &result {
                    Ok(p) => {
                        let t = p.camera_from_cube.translation_mm;
                        println!(
                            "{}: cube at t_mm ({:.2}, {:.2}, {:.2}), {} inlier marker(s) {:?}, outliers {:?}, reproj {:.3} px",
                            image.display(),
                            t.x,
                            t.y,
                            t.z,
                            p.inlier_ids.len(),
                            p.inlier_ids,
                            p.outlier_ids,
                            p.reproj_px
                        );
                    }
                    Err(e) => println!("{}: no cube pose: {e}", image.display()),
                }
            }
            if let Some(out) = overlay_out {
                overlay::draw_detections(&mut rgb, &found);
                if let Ok(p) = &result {
                    overlay::draw_cube(&mut rgb, &k, &cube_file, &p.camera_from_cube);
                }
                write_overlay(&out, &rgb)?;
            }
        }
        CubeCommand::Bench { frames, seed, size, clutter, backgrounds, json } => {
            let (_, assets) = crate::backgrounds_and_assets(backgrounds.as_deref())?;
            let r = egograsp_host::calib::bench::rig_benchmark(seed, frames, size.0, size.1, clutter, assets);
            if json {
                println!("{}", serde_json::to_string_pretty(&r)?);
            } else {
                println!("rig frames {} ({} views) at {}x{}, seed {seed}", r.frames, r.views, size.0, size.1);
                println!(
                    "markers: {} of {} readable detected ({:.2} %), wrong ids {}",
                    r.readable_detected,
                    r.readable_markers,
                    100.0 * r.readable_detected as f64 / r.readable_markers.max(1) as f64,
                    r.wrong_ids
                );
                println!(
                    "corner error: mean {:.3} px, median {:.3} px, p99 {:.3} px",
                    r.corner_error_mean_px, r.corner_error_median_px, r.corner_error_p99_px
                );
                println!(
                    "cube pose ({} views): translation median {:.3} mm (p90 {:.3}), rotation median {:.3}° (p90 {:.3}°)",
                    r.cube_poses,
                    r.cube_translation_median_mm,
                    r.cube_translation_p90_mm,
                    r.cube_rotation_median_deg,
                    r.cube_rotation_p90_deg
                );
                println!(
                    "marker-free views (hands, objects, textures): {}, false ids {}",
                    r.clutter_views, r.clutter_false_ids
                );
                println!(
                    "time per view (p50, one thread): detection {:.2} ms, detection + cube pose {:.2} ms",
                    r.detect_p50_ms, r.detect_and_cube_p50_ms
                );
            }
        }
        CubeCommand::Print { cube, out } => {
            let c = read_cube(&cube)?;
            write_file(&out, &print::cube_svg(&c))?;
            println!("{}: cube net at 1:1; print at 100 % and check the 100 mm ruler", out.display());
        }
        CubeCommand::New { dict, edge_mm, out } => {
            if !(edge_mm.is_finite() && edge_mm > 0.0) {
                anyhow::bail!("--edge-mm {edge_mm}: must be a positive edge in millimetres");
            }
            let c = ArucoCube::new(dictionary(&dict)?, edge_mm);
            std::fs::write(&out, c.to_json()).with_context(|| format!("{}: cannot write", out.display()))?;
            println!(
                "{}: {} markers of {}, edge {edge_mm} mm, marker {} mm",
                out.display(),
                c.markers.len(),
                c.dictionary,
                c.marker_mm
            );
        }
    }
    Ok(())
}

#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum BoardKind {
    /// OpenCV's aruco::GridBoard.
    Grid,
    /// OpenCV's aruco::CharucoBoard (top-left square black).
    Charuco,
}

#[derive(Subcommand)]
pub enum BoardCommand {
    /// Write a board file (OpenCV's layouts; origin top-left, x right, y down).
    New {
        #[arg(long, value_enum)]
        kind: BoardKind,
        #[arg(long, default_value = "DICT_6X6_250")]
        dict: String,
        /// Markers (grid) or squares (ChArUco) across.
        #[arg(long)]
        cols: usize,
        #[arg(long)]
        rows: usize,
        #[arg(long)]
        marker_mm: f64,
        /// Grid: gap between markers.
        #[arg(long)]
        separation_mm: Option<f64>,
        /// ChArUco: side of a chessboard square.
        #[arg(long)]
        square_mm: Option<f64>,
        #[arg(long, default_value_t = 0)]
        first_id: usize,
        #[arg(long)]
        out: PathBuf,
    },
    /// The board as SVG at 1:1 with a 100 mm check ruler.
    Print {
        #[arg(long)]
        board: PathBuf,
        #[arg(long)]
        out: PathBuf,
    },
}

#[derive(Subcommand)]
pub enum CalibCommand {
    /// Intrinsics (fx, fy, cx, cy, distortion) from 10 or more views of the cube or a board.
    Intrinsics {
        /// The calibration images (one camera, one size).
        #[arg(required = true)]
        images: Vec<PathBuf>,
        /// cube:CUBE.json or board:BOARD.json.
        #[arg(long)]
        target: String,
        /// K.json to write.
        #[arg(long)]
        out: PathBuf,
        /// Also write OpenCV's FileStorage YAML (camera_matrix, distortion_coefficients).
        #[arg(long)]
        opencv_yaml: Option<PathBuf>,
        #[arg(long, value_enum, default_value = "radial")]
        model: DistortionModel,
        /// Print the full result as JSON.
        #[arg(long)]
        json: bool,
    },
    /// A rig from a session folder (frames/NNNNNN.json naming each camera's image, cube.json):
    /// camera_from_cube per view, the fixed cameras' extrinsics, the moving camera per frame.
    Rig {
        session: PathBuf,
        /// CAMERA=K.json, once per camera.
        #[arg(long = "intrinsics", value_name = "CAMERA=K.json")]
        intrinsics: Vec<String>,
        /// Cameras that move during the session (default: `ego` where there is one).
        #[arg(long)]
        moving: Vec<String>,
        /// The fixed camera whose frame is the rig's (default: the first fixed one by name).
        #[arg(long)]
        reference: Option<String>,
        /// The cube file (default: SESSION/cube.json).
        #[arg(long)]
        cube: Option<PathBuf>,
        /// Skip the bundle adjustment (the fixed cameras from the consensus alone).
        #[arg(long)]
        no_bundle: bool,
        #[arg(long)]
        out: PathBuf,
    },
    /// Benchmarks on rendered views with known truth.
    Bench {
        #[command(subcommand)]
        what: CalibBench,
    },
}

#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum BenchTarget {
    Cube,
    Grid,
    Charuco,
}

#[derive(Subcommand)]
pub enum CalibBench {
    /// Intrinsics from rendered views of a target through a known distorted camera.
    Intrinsics {
        #[arg(long, value_enum, default_value = "cube")]
        target: BenchTarget,
        #[arg(long, default_value_t = 15)]
        views: usize,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        #[arg(long, default_value = "1280x720", value_parser = crate::parse_size)]
        size: (u32, u32),
        #[arg(long, value_enum, default_value = "radial")]
        model: DistortionModel,
        /// Also write the views (PNG), the target file and the true K.json here.
        #[arg(long)]
        write_views: Option<PathBuf>,
        #[arg(long)]
        json: bool,
    },
    /// A rendered rig session: fixed-camera extrinsics with and without bundle adjustment.
    Rig {
        #[arg(long, default_value_t = 50)]
        frames: usize,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        #[arg(long, default_value = "1280x720", value_parser = crate::parse_size)]
        size: (u32, u32),
        /// Calibrate each camera's intrinsics from its own views in the session first.
        #[arg(long)]
        self_calibrate: bool,
        #[arg(long)]
        json: bool,
    },
}

fn positive(flag: &str, v: f64) -> Result<f64> {
    if v.is_finite() && v > 0.0 { Ok(v) } else { anyhow::bail!("{flag} {v}: must be a positive length in millimetres") }
}

fn read_board(path: &Path) -> Result<Board> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("{}: cannot read the board file", path.display()))?;
    Board::from_json(&text).with_context(|| format!("{}: bad board file", path.display()))
}

/// Writes through a temporary file and a rename, so an existing file is never left half
/// written.
pub(crate) fn write_file(path: &Path, text: &str) -> Result<()> {
    let tmp = path.with_extension("tmp-write");
    std::fs::write(&tmp, text).with_context(|| format!("{}: cannot write", path.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("{}: cannot write", path.display()))
}

pub fn board(command: BoardCommand) -> Result<()> {
    match command {
        BoardCommand::New { kind, dict, cols, rows, marker_mm, separation_mm, square_mm, first_id, out } => {
            let dict = dictionary(&dict)?;
            positive("--marker-mm", marker_mm)?;
            let mut b = match kind {
                BoardKind::Grid => {
                    let sep = separation_mm.unwrap_or(0.2 * marker_mm);
                    Board::grid(dict, cols, rows, marker_mm, sep)
                }
                BoardKind::Charuco => {
                    let Some(square) = square_mm else { anyhow::bail!("--kind charuco needs --square-mm") };
                    Board::charuco(dict, cols, rows, positive("--square-mm", square)?, marker_mm)
                }
            };
            b.first_id = first_id;
            // The same checks a board file gets when it is read.
            let b = Board::from_json(&b.to_json()).context("the board asked for is not valid")?;
            write_file(&out, &b.to_json())?;
            let size = b.size_mm();
            println!(
                "{}: {} markers of {}, ids {}-{}, pattern {:.1} x {:.1} mm",
                out.display(),
                b.marker_count(),
                b.dictionary,
                b.first_id,
                b.first_id + b.marker_count() - 1,
                size.x,
                size.y
            );
        }
        BoardCommand::Print { board, out } => {
            let b = read_board(&board)?;
            write_file(&out, &print::board_svg(&b))?;
            println!("{}: print at 100 % and check the 100 mm ruler", out.display());
        }
    }
    Ok(())
}

/// `cube:PATH` or `board:PATH`.
fn read_target(spec: &str) -> Result<(TargetSpec, Target)> {
    let (kind, path) = spec
        .split_once(':')
        .ok_or_else(|| anyhow::anyhow!("--target {spec}: expected cube:CUBE.json or board:BOARD.json"))?;
    let t = match kind {
        "cube" => TargetSpec::Cube(Arc::new(read_cube(Path::new(path))?)),
        "board" => TargetSpec::Board(Arc::new(read_board(Path::new(path))?)),
        other => anyhow::bail!("--target {spec}: unknown target kind `{other}` (cube or board)"),
    };
    let target = t.target();
    Ok((t, target))
}

fn opencv_yaml(k: &Intrinsics, rms: f64) -> String {
    format!(
        "%YAML:1.0\n---\nimage_width: {}\nimage_height: {}\ncamera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [ {:e}, 0., {:e}, 0., {:e}, {:e}, 0., 0., 1. ]\ndistortion_coefficients: !!opencv-matrix\n   rows: 1\n   cols: 5\n   dt: d\n   data: [ {:e}, {:e}, {:e}, {:e}, {:e} ]\navg_reprojection_error: {:e}\n",
        k.width, k.height, k.fx, k.cx, k.fy, k.cy, k.k1, k.k2, k.p1, k.p2, k.k3, rms
    )
}

fn print_calibration(cal: &IntrinsicsCalibration) {
    println!("{:<28} {:>7} {:>9} {:>7}  flags", "view", "markers", "rms px", "tilt°");
    for v in &cal.views {
        let rms = v.rms_px.map_or("-".to_string(), |e| format!("{e:.3}"));
        println!("{:<28} {:>7} {:>9} {:>7.1}  {}", v.name, v.markers, rms, v.tilt_deg, v.flags.join("; "));
    }
    let k = cal.intrinsics;
    let s = cal.std_dev;
    println!(
        "fx {:.3} ± {:.3}  fy {:.3} ± {:.3}  cx {:.3} ± {:.3}  cy {:.3} ± {:.3} (px)",
        k.fx, s[0], k.fy, s[1], k.cx, s[2], k.cy, s[3]
    );
    println!(
        "dist [k1, k2, p1, p2, k3] = [{:.6}, {:.6}, {:.6}, {:.6}, {:.6}]  (±[{:.6}, {:.6}, {:.6}, {:.6}, {:.6}])",
        k.k1, k.k2, k.p1, k.p2, k.k3, s[4], s[5], s[6], s[7], s[8]
    );
    println!(
        "RMS reprojection error {:.4} px over {} corners in {} views",
        cal.rms_px,
        cal.points,
        cal.views.iter().filter(|v| v.used).count()
    );
    for w in &cal.warnings {
        println!("warning: {w}");
    }
}

fn calibration_json(cal: &IntrinsicsCalibration) -> serde_json::Value {
    json!({
        "intrinsics": IntrinsicsFile::from_intrinsics(&cal.intrinsics),
        "initial": IntrinsicsFile::from_intrinsics(&cal.initial),
        "rms_px": cal.rms_px,
        "std_dev": {"fx": cal.std_dev[0], "fy": cal.std_dev[1], "cx": cal.std_dev[2], "cy": cal.std_dev[3],
                    "dist": &cal.std_dev[4..]},
        "points": cal.points,
        "views": cal.views,
        "warnings": cal.warnings,
    })
}

/// `CAMERA=PATH` pairs.
fn camera_intrinsics(pairs: &[String]) -> Result<BTreeMap<String, Intrinsics>> {
    let mut out = BTreeMap::new();
    for p in pairs {
        let (name, path) =
            p.split_once('=').ok_or_else(|| anyhow::anyhow!("--intrinsics {p}: expected CAMERA=K.json"))?;
        out.insert(name.to_string(), IntrinsicsFile::read(Path::new(path))?);
    }
    Ok(out)
}

/// The session's frames: (index, camera → image path), from frames/*.json's `views.*.rgb`
/// (other fields, ground truth included, are not read).
pub(crate) fn read_session(dir: &Path) -> Result<Vec<(usize, BTreeMap<String, PathBuf>)>> {
    let frames_dir = dir.join("frames");
    let mut files: Vec<PathBuf> = std::fs::read_dir(&frames_dir)
        .with_context(|| format!("{}: not a session folder (no frames/)", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "json"))
        .collect();
    files.sort();
    if files.is_empty() {
        anyhow::bail!("{}: no frame files (NNNNNN.json)", frames_dir.display());
    }
    let mut out = Vec::with_capacity(files.len());
    for f in files {
        let text = std::fs::read_to_string(&f).with_context(|| format!("{}: cannot read", f.display()))?;
        let v: serde_json::Value =
            serde_json::from_str(&text).with_context(|| format!("{}: not valid JSON", f.display()))?;
        let index = v["index"]
            .as_u64()
            .ok_or_else(|| anyhow::anyhow!("{}: field `index`: missing or not a number", f.display()))?
            as usize;
        let views = v["views"]
            .as_object()
            .ok_or_else(|| anyhow::anyhow!("{}: field `views`: missing or not an object", f.display()))?;
        let mut cams = BTreeMap::new();
        for (name, view) in views {
            let rgb = view["rgb"]
                .as_str()
                .ok_or_else(|| anyhow::anyhow!("{}: field `views.{name}.rgb`: missing or not a path", f.display()))?;
            cams.insert(name.clone(), dir.join(rgb));
        }
        out.push((index, cams));
    }
    Ok(out)
}

pub fn calib(command: CalibCommand) -> Result<()> {
    match command {
        CalibCommand::Intrinsics { images, target, out, opencv_yaml: yaml, model, json } => {
            let (_, target) = read_target(&target)?;
            let mut size: Option<(u32, u32, &Path)> = None;
            let mut grays = Vec::with_capacity(images.len());
            for path in &images {
                let rgb = read_image(path)?;
                let (w, h) = rgb.dimensions();
                match size {
                    None => size = Some((w, h, path)),
                    Some((w0, h0, first)) if (w0, h0) != (w, h) => anyhow::bail!(
                        "{}: {w}x{h}, but {} is {w0}x{h0}: one camera, one size",
                        path.display(),
                        first.display()
                    ),
                    Some(_) => {}
                }
                grays.push((path.display().to_string(), gray(&rgb)));
            }
            let cal = intrinsics::calibrate_images(&grays, &target, &IntrinsicsOptions { model, ..Default::default() })
                .context("calibration failed")?;
            write_file(&out, &serde_json::to_string_pretty(&IntrinsicsFile::from_intrinsics(&cal.intrinsics))?)?;
            if let Some(y) = &yaml {
                write_file(y, &opencv_yaml(&cal.intrinsics, cal.rms_px))?;
            }
            if json {
                println!("{}", serde_json::to_string_pretty(&calibration_json(&cal))?);
            } else {
                print_calibration(&cal);
                println!("wrote {}", out.display());
            }
        }
        CalibCommand::Rig { session, intrinsics, moving, reference, cube, no_bundle, out } => {
            let cube_path = cube.unwrap_or_else(|| session.join("cube.json"));
            let cube_file = read_cube(&cube_path)?;
            let frames = read_session(&session)?;
            let ks = camera_intrinsics(&intrinsics)?;
            let names: Vec<String> = frames
                .iter()
                .flat_map(|f| f.1.keys().cloned())
                .collect::<std::collections::BTreeSet<_>>()
                .into_iter()
                .collect();
            let moving: Vec<String> =
                if moving.is_empty() { names.iter().filter(|n| *n == "ego").cloned().collect() } else { moving };
            for m in &moving {
                if !names.contains(m) {
                    anyhow::bail!("--moving {m}: the session has cameras {names:?}");
                }
            }
            let mut cameras = Vec::new();
            for n in &names {
                let Some(k) = ks.get(n) else {
                    anyhow::bail!(
                        "camera `{n}` has no intrinsics: give --intrinsics {n}=K.json (`calib intrinsics` writes one)"
                    )
                };
                cameras.push(RigCamera { name: n.clone(), intrinsics: *k, fixed: !moving.contains(n) });
            }
            let reference = match reference {
                Some(r) => names
                    .iter()
                    .position(|n| *n == r)
                    .ok_or_else(|| anyhow::anyhow!("--reference {r}: the session has cameras {names:?}"))?,
                None => cameras
                    .iter()
                    .position(|c| c.fixed)
                    .ok_or_else(|| anyhow::anyhow!("no fixed camera in the session (all are --moving)"))?,
            };
            let dict = cube_file.dictionary.dictionary();
            let mut skipped = 0usize;
            let mut inputs = Vec::with_capacity(frames.len());
            for (index, views) in &frames {
                let mut detections = Vec::with_capacity(cameras.len());
                for cam in &cameras {
                    let Some(path) = views.get(&cam.name) else {
                        detections.push(None);
                        continue;
                    };
                    // An unreadable frame is counted and skipped, not fatal.
                    match image::open(path) {
                        Ok(img) => detections.push(Some(detect(
                            &img.to_luma8(),
                            &dict,
                            Some(&cam.intrinsics),
                            &DetectorParams::default(),
                        ))),
                        Err(e) => {
                            log::warn!("{}: skipped: {e}", path.display());
                            skipped += 1;
                            detections.push(None);
                        }
                    }
                }
                inputs.push(RigFrameInput { index: *index, detections });
            }
            let sol = solve_rig(
                &cameras,
                reference,
                &cube_file,
                &inputs,
                &RigOptions { bundle_adjust: !no_bundle, ..Default::default() },
            )?;
            let mut file = sol.to_file(&cameras, &cube_path.display().to_string());
            if skipped > 0 {
                file.warnings.push(format!("{skipped} image(s) could not be read and were skipped"));
            }
            write_file(&out, &serde_json::to_string_pretty(&file)?)?;
            println!("{}: {} frames, reference `{}`", session.display(), frames.len(), cameras[reference].name);
            for (name, c) in &file.cameras {
                let pose = c.camera_from_reference.as_ref().map(|r| {
                    let t = r.translation_mm;
                    format!("t_mm ({:.2}, {:.2}, {:.2})", t[0], t[1], t[2])
                });
                println!(
                    "  {name:<8} {:<7} cube in {:>4} frames  {}",
                    if c.fixed { "fixed" } else { "moving" },
                    c.frames_with_cube,
                    pose.unwrap_or_else(|| if c.fixed { "no extrinsics".into() } else { "per frame".into() })
                );
            }
            let b = &file.bundle_adjustment;
            if b.enabled {
                println!(
                    "bundle adjustment: {} corners, RMS {:.4} -> {:.4} px in {} iterations",
                    b.observations, b.rms_before_px, b.rms_after_px, b.iterations
                );
            }
            for w in &file.warnings {
                println!("warning: {w}");
            }
            println!("wrote {}", out.display());
        }
        CalibCommand::Bench { what } => calib_bench(what)?,
    }
    Ok(())
}

fn calib_bench(what: CalibBench) -> Result<()> {
    match what {
        CalibBench::Intrinsics { target, views, seed, size, model, write_views, json } => {
            let (spec, name) = match target {
                BenchTarget::Cube => (TargetSpec::Cube(Arc::new(egograsp_host::synth::sequences::rig_cube())), "cube"),
                BenchTarget::Grid => {
                    (TargetSpec::Board(Arc::new(Board::grid(DictionaryName::Dict6x6_250, 5, 7, 30.0, 6.0))), "grid")
                }
                BenchTarget::Charuco => (
                    TargetSpec::Board(Arc::new(Board::charuco(DictionaryName::Dict5x5_100, 7, 5, 36.0, 27.0))),
                    "charuco",
                ),
            };
            let (w, h) = size;
            let (report, cal, images) = synthetic::intrinsics_benchmark(&spec, name, views, seed, w, h, model)?;
            if let Some(dir) = write_views {
                std::fs::create_dir_all(&dir).with_context(|| format!("{}: cannot create", dir.display()))?;
                let truth = synthetic::bench_camera(w, h, model);
                for (i, img) in images.iter().enumerate() {
                    let p = dir.join(format!("view{i:02}.png"));
                    img.save(&p).with_context(|| format!("{}: cannot write", p.display()))?;
                }
                let target_json = match &spec {
                    TargetSpec::Cube(c) => ("cube.json", c.to_json()),
                    TargetSpec::Board(b) => ("board.json", b.to_json()),
                };
                write_file(&dir.join(target_json.0), &target_json.1)?;
                write_file(
                    &dir.join("K_true.json"),
                    &serde_json::to_string_pretty(&IntrinsicsFile::from_intrinsics(&truth))?,
                )?;
            }
            if json {
                println!("{}", serde_json::to_string_pretty(&report)?);
            } else {
                print_calibration(&cal);
                println!(
                    "{name}, {views} views at {w}x{h} (σ 2 noise), {} markers: fx {:+.4} %, fy {:+.4} %, cx {:+.3} px, cy {:+.3} px; \
                     undistorted points off by mean {:.3} px, max {:.3} px; rays off by mean {:.3} px, max {:.3} px; \
                     detection + solve {:.2} s",
                    report.markers_detected,
                    report.fx_error_pct,
                    report.fy_error_pct,
                    report.cx_error_px,
                    report.cy_error_px,
                    report.undistortion_error_mean_px,
                    report.undistortion_error_max_px,
                    report.ray_error_mean_px,
                    report.ray_error_max_px,
                    report.detect_and_solve_secs
                );
            }
        }
        CalibBench::Rig { frames, seed, size, self_calibrate, json } => {
            let r = synthetic::rig_session_benchmark(seed, frames, size.0, size.1, self_calibrate)
                .map_err(|e| anyhow::anyhow!(e))?;
            if json {
                println!("{}", serde_json::to_string_pretty(&r)?);
            } else {
                println!(
                    "rig session: {} frames at {}x{}, seed {seed}, intrinsics: {}; cube found in {:?} frames (ego, left, right)",
                    r.frames, size.0, size.1, r.intrinsics, r.frames_with_cube
                );
                println!(
                    "right from left, consensus (mean of agreeing frames): {:.3} mm, {:.4}°",
                    r.joint_translation_error_mm, r.joint_rotation_error_deg
                );
                println!(
                    "right from left, bundle-adjusted:                   {:.3} mm, {:.4}°  (RMS {:.4} -> {:.4} px, {} iterations)",
                    r.bundle_translation_error_mm,
                    r.bundle_rotation_error_deg,
                    r.rms_before_bundle_px,
                    r.rms_after_bundle_px,
                    r.bundle_iterations
                );
                println!(
                    "moving camera per frame: median {:.3} mm {:.4}°, p90 {:.3} mm; solve {:.2} s",
                    r.ego_translation_median_mm, r.ego_rotation_median_deg, r.ego_translation_p90_mm, r.solve_secs
                );
                for w in &r.warnings {
                    println!("warning: {w}");
                }
            }
        }
    }
    Ok(())
}
