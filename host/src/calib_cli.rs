//! The calibration commands: `aruco detect`, `aruco pose`, `cube pose`, `cube new`.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use clap::Subcommand;
use egograsp_host::aruco::{ArucoCube, DictionaryName};
use egograsp_host::calib::cube::{CubeParams, cube_pose};
use egograsp_host::calib::pose::{MarkerPose, marker_poses};
use egograsp_host::calib::{IntrinsicsFile, overlay};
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
