//! `capture pairs`: records the paper's pairs (each camera's view with the object in hand,
//! then the same hand with the object removed) from V4L2 cameras through the device's capture
//! code, or takes them from image folders; shows the onion-skin aid while the second set is
//! lined up; scores how still the hand stayed and keeps only the pairs that pass. The output
//! is a rig session (`frames/NNNNNN.json` naming the no-object views, the with-object images
//! beside them) that `calib rig`, `annotate` and `annotate rounds` take.

use std::collections::BTreeMap;
use std::io::BufRead;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};

use anyhow::{Context, Result};
use clap::Subcommand;
use egograsp::source::{FrameBuf, FrameSource};
use egograsp_host::annotate::pairs::{MAX_CHANGED_SHARE, onion_skin, stillness_keyed};
use image::RgbImage;
use serde::Serialize;

#[derive(Subcommand)]
pub enum CaptureCommand {
    /// Pairs: every camera's view with the object in hand, then the same hand without it.
    /// From V4L2 cameras (`--camera NAME=/dev/videoN`, one per rig camera; Enter captures a
    /// set, the onion skin is written to --preview while the second set is lined up) or from
    /// folders (`--from DIR` with DIR/with/NNNNNN_CAMERA.png and DIR/without/NNNNNN_CAMERA.png).
    /// Pairs whose hand moved are rejected with their score; the rest go to OUT.
    Pairs {
        #[arg(long)]
        out: PathBuf,
        /// A V4L2 camera: NAME=DEVICE[:WIDTHxHEIGHT[:yuyv|mjpeg]] (default 1280x720 mjpeg).
        #[arg(long = "camera")]
        cameras: Vec<String>,
        /// Image folders instead of cameras.
        #[arg(long, conflicts_with = "cameras")]
        from: Option<PathBuf>,
        /// Pairs to record from cameras.
        #[arg(long, default_value_t = 10)]
        pairs: usize,
        /// Where the onion skin (the first set at 50 % over the live view) is refreshed,
        /// PREVIEW/onion_CAMERA.jpg, about five times a second (open it in an image viewer that
        /// reloads, or a browser).
        #[arg(long)]
        preview: Option<PathBuf>,
        /// Reject pairs whose changed share of the hand is over this.
        #[arg(long, default_value_t = MAX_CHANGED_SHARE)]
        max_changed: f64,
        /// Keep every pair without the stillness check (no green screen behind the hand).
        #[arg(long)]
        no_qa: bool,
    },
}

/// A view of a pair whose stillness was scored.
#[derive(Debug, Clone, Serialize)]
pub struct ViewScore {
    pub camera: String,
    pub changed_share: Option<f64>,
    pub screen_share: Option<f64>,
}

/// One pair of the capture log (OUT/capture.json).
#[derive(Debug, Clone, Serialize)]
pub struct PairLog {
    pub pair: usize,
    /// The session frame it became; None for a rejected pair.
    pub frame: Option<usize>,
    pub accepted: bool,
    pub views: Vec<ViewScore>,
    pub reason: Option<String>,
}

/// The screen must fill at least this share of a no-object view for the keyed masks to mean
/// anything.
const MIN_SCREEN_SHARE: f64 = 0.2;

/// Scores a pair's views and decides: every view must pass.
fn judge(pair: usize, sets: &BTreeMap<String, (RgbImage, RgbImage)>, max_changed: f64, no_qa: bool) -> Result<PairLog> {
    let mut views = Vec::new();
    let mut reason = None;
    for (camera, (with, without)) in sets {
        if no_qa {
            views.push(ViewScore { camera: camera.clone(), changed_share: None, screen_share: None });
            continue;
        }
        let (score, screen) = stillness_keyed(with, without).ok_or_else(|| {
            anyhow::anyhow!(
                "pair {pair}, camera {camera}: the two images differ in size ({:?} and {:?})",
                with.dimensions(),
                without.dimensions()
            )
        })?;
        if screen < MIN_SCREEN_SHARE {
            anyhow::bail!(
                "pair {pair}, camera {camera}: {:.0} % of the no-object view is green screen: the stillness check keys \
                 the hand and the object from the screen; capture in front of one, or pass --no-qa",
                100.0 * screen
            );
        }
        if reason.is_none() && score.changed_share > max_changed {
            reason = Some(format!(
                "camera {camera}: {:.4} of the hand changed (over {max_changed}): the hand moved between the sets",
                score.changed_share
            ));
        }
        views.push(ViewScore {
            camera: camera.clone(),
            changed_share: Some(score.changed_share),
            screen_share: Some(screen),
        });
    }
    Ok(PairLog { pair, frame: None, accepted: reason.is_none(), views, reason })
}

/// Writes an accepted pair as session frame `frame`.
fn write_frame(out: &Path, frame: usize, sets: &BTreeMap<String, (RgbImage, RgbImage)>, log: &PairLog) -> Result<()> {
    let mut views = serde_json::Map::new();
    let mut with = serde_json::Map::new();
    for (camera, (w, wo)) in sets {
        let rel = format!("frames/{frame:06}_{camera}.png");
        let rel_w = format!("with_object/{frame:06}_{camera}.png");
        for (img, rel) in [(wo, &rel), (w, &rel_w)] {
            let p = out.join(rel);
            img.save(&p).with_context(|| format!("{}: cannot write", p.display()))?;
        }
        views.insert(camera.clone(), serde_json::json!({ "rgb": rel }));
        with.insert(camera.clone(), serde_json::json!(rel_w));
    }
    let record = serde_json::json!({
        "index": frame,
        "views": views,
        "with_object": with,
        "stillness": log.views,
    });
    crate::calib_cli::write_file(&out.join(format!("frames/{frame:06}.json")), &serde_json::to_string_pretty(&record)?)
}

/// The pairs of a folder: DIR/with/NNNNNN_CAMERA.png and DIR/without/NNNNNN_CAMERA.png (any
/// image format), grouped by NNNNNN.
/// Pair name → camera → (with-object file, no-object file).
type FolderPairs = BTreeMap<String, BTreeMap<String, (PathBuf, PathBuf)>>;

fn folder_pairs(dir: &Path) -> Result<FolderPairs> {
    let mut out: FolderPairs = BTreeMap::new();
    let with_dir = dir.join("with");
    let rd = std::fs::read_dir(&with_dir)
        .with_context(|| format!("{}: cannot read (expected with/ and without/)", with_dir.display()))?;
    for e in rd.flatten() {
        let p = e.path();
        let Some(stem) = p.file_stem().map(|s| s.to_string_lossy().to_string()) else { continue };
        let Some((pair, camera)) = stem.split_once('_') else { continue };
        let Some(ext) = p.extension() else { continue };
        let partner = dir.join("without").join(p.file_name().unwrap_or_default()).with_extension(ext);
        if !partner.is_file() {
            anyhow::bail!("{}: no partner {} in without/", p.display(), partner.display());
        }
        out.entry(pair.to_string()).or_default().insert(camera.to_string(), (p, partner));
    }
    if out.is_empty() {
        anyhow::bail!("{}: no NNNNNN_CAMERA image", with_dir.display());
    }
    Ok(out)
}

fn open_image(p: &Path) -> Result<RgbImage> {
    Ok(image::open(p).with_context(|| format!("{}: cannot decode", p.display()))?.to_rgb8())
}

/// A V4L2 camera of the rig, read by the device's own capture code.
struct LiveCamera {
    name: String,
    source: egograsp::camera::V4l2Source,
    buf: FrameBuf,
}

fn parse_camera(spec: &str) -> Result<egograsp::camera::CameraConfig> {
    let (name, rest) =
        spec.split_once('=').ok_or_else(|| anyhow::anyhow!("--camera `{spec}`: expected NAME=DEVICE"))?;
    let mut parts = rest.split(':');
    let device = parts.next().unwrap_or_default().to_string();
    let (mut width, mut height, mut format) = (1280usize, 720usize, egograsp::board::PixelFormat::Mjpeg);
    if let Some(size) = parts.next() {
        let (w, h) = size
            .split_once('x')
            .and_then(|(w, h)| Some((w.parse().ok()?, h.parse().ok()?)))
            .ok_or_else(|| anyhow::anyhow!("--camera `{spec}`: size `{size}` is not WIDTHxHEIGHT"))?;
        (width, height) = (w, h);
    }
    if let Some(f) = parts.next() {
        format = match f {
            "yuyv" => egograsp::board::PixelFormat::Yuyv,
            "mjpeg" => egograsp::board::PixelFormat::Mjpeg,
            other => anyhow::bail!("--camera `{spec}`: format `{other}` is not yuyv or mjpeg"),
        };
    }
    if name.is_empty() || device.is_empty() {
        anyhow::bail!("--camera `{spec}`: expected NAME=DEVICE");
    }
    Ok(egograsp::camera::CameraConfig {
        device,
        pixel_format: format,
        width,
        height,
        fps: 30,
        orientation: Default::default(),
        give_up_after: std::time::Duration::from_secs(10),
    })
}

/// The driver's queue holds this many frames; a set is captured after reading past them, so
/// that it shows the moment Enter was pressed, not the queue's oldest frame.
const STALE_FRAMES: usize = 4;

/// A frame taken now: the queued (stale) frames are read and dropped first.
fn grab_fresh(cam: &mut LiveCamera) -> Result<RgbImage> {
    for _ in 0..STALE_FRAMES {
        grab(cam)?;
    }
    grab(cam)
}

fn grab(cam: &mut LiveCamera) -> Result<RgbImage> {
    cam.source
        .next_frame(&mut cam.buf)
        .with_context(|| format!("camera {}", cam.name))?
        .ok_or_else(|| anyhow::anyhow!("camera {}: the stream ended", cam.name))?;
    RgbImage::from_raw(cam.buf.width as u32, cam.buf.height as u32, cam.buf.data.clone())
        .ok_or_else(|| anyhow::anyhow!("camera {}: frame of the wrong size", cam.name))
}

fn wait_enter(prompt: &str) -> Result<()> {
    eprintln!("{prompt}");
    let mut line = String::new();
    std::io::stdin().lock().read_line(&mut line).context("stdin")?;
    Ok(())
}

pub fn capture(command: CaptureCommand) -> Result<()> {
    let CaptureCommand::Pairs { out, cameras, from, pairs, preview, max_changed, no_qa } = command;
    std::fs::create_dir_all(out.join("frames")).with_context(|| format!("{}: cannot create", out.display()))?;
    std::fs::create_dir_all(out.join("with_object")).with_context(|| format!("{}: cannot create", out.display()))?;
    // Frames already in OUT are kept: a new capture appends after them.
    let mut next_frame = crate::calib_cli::read_session(&out).map(|s| s.len()).unwrap_or(0);
    let mut log: Vec<PairLog> = Vec::new();
    let mut record = |pair: usize, sets: &BTreeMap<String, (RgbImage, RgbImage)>| -> Result<bool> {
        let mut l = judge(pair, sets, max_changed, no_qa)?;
        if l.accepted {
            write_frame(&out, next_frame, sets, &l)?;
            l.frame = Some(next_frame);
            next_frame += 1;
        }
        eprintln!(
            "pair {pair}: {} ({})",
            if l.accepted { "accepted" } else { "rejected" },
            l.views
                .iter()
                .map(|v| format!("{} {}", v.camera, v.changed_share.map_or("unchecked".into(), |s| format!("{s:.4}"))))
                .collect::<Vec<_>>()
                .join(", ")
        );
        if let Some(r) = &l.reason {
            eprintln!("  {r}");
        }
        let accepted = l.accepted;
        log.push(l);
        Ok(accepted)
    };
    match from {
        Some(dir) => {
            for (i, (_, views)) in folder_pairs(&dir)?.into_iter().enumerate() {
                let mut sets = BTreeMap::new();
                for (camera, (w, wo)) in views {
                    sets.insert(camera, (open_image(&w)?, open_image(&wo)?));
                }
                record(i, &sets)?;
            }
        }
        None => {
            if cameras.is_empty() {
                anyhow::bail!("give --camera NAME=DEVICE (one per rig camera) or --from DIR");
            }
            let mut live = Vec::new();
            for spec in &cameras {
                let cfg = parse_camera(spec)?;
                let name = spec.split_once('=').map(|(n, _)| n.to_string()).unwrap_or_default();
                let (w, h) = (cfg.width, cfg.height);
                let source = egograsp::camera::V4l2Source::open(cfg).with_context(|| format!("camera {name}"))?;
                live.push(LiveCamera { name, source, buf: FrameBuf::new(w, h) });
            }
            let live = Arc::new(Mutex::new(live));
            let mut pair = 0;
            let mut kept = 0;
            while kept < pairs {
                wait_enter(&format!("pair {pair}: hold the object; Enter captures the with-object set"))?;
                let with: BTreeMap<String, RgbImage> = {
                    let mut cams = live.lock().map_err(|_| anyhow::anyhow!("camera thread failed"))?;
                    cams.iter_mut().map(|c| Ok((c.name.clone(), grab_fresh(c)?))).collect::<Result<_>>()?
                };
                // The onion skin while the object is taken away: the with-object set at 50 %
                // over each live view, refreshed until Enter.
                let stop = Arc::new(AtomicBool::new(false));
                let painter = preview.clone().map(|dir| {
                    let (stop, live, with) = (stop.clone(), live.clone(), with.clone());
                    std::thread::spawn(move || -> Result<()> {
                        std::fs::create_dir_all(&dir).with_context(|| format!("{}: cannot create", dir.display()))?;
                        while !stop.load(Ordering::Relaxed) {
                            if let Ok(mut cams) = live.lock() {
                                for c in cams.iter_mut() {
                                    let frame = grab(c)?;
                                    let blend = with.get(&c.name).map_or(frame.clone(), |w| onion_skin(w, &frame, 0.5));
                                    let (tmp, dst) = (
                                        dir.join(format!(".onion_{}.jpg", c.name)),
                                        dir.join(format!("onion_{}.jpg", c.name)),
                                    );
                                    blend.save(&tmp).with_context(|| format!("{}", tmp.display()))?;
                                    std::fs::rename(&tmp, &dst).with_context(|| format!("{}", dst.display()))?;
                                }
                            }
                            std::thread::sleep(std::time::Duration::from_millis(200));
                        }
                        Ok(())
                    })
                });
                wait_enter(
                    "remove the object, keep the hand where it was (onion skin in --preview); Enter captures the no-object set",
                )?;
                stop.store(true, Ordering::Relaxed);
                if let Some(p) = painter {
                    p.join().map_err(|_| anyhow::anyhow!("onion-skin thread panicked"))??;
                }
                let mut sets = BTreeMap::new();
                {
                    let mut cams = live.lock().map_err(|_| anyhow::anyhow!("camera thread failed"))?;
                    for c in cams.iter_mut() {
                        let without = grab_fresh(c)?;
                        if let Some(w) = with.get(&c.name) {
                            sets.insert(c.name.clone(), (w.clone(), without));
                        }
                    }
                }
                if record(pair, &sets)? {
                    kept += 1;
                } else {
                    eprintln!("  capture that pair again");
                }
                pair += 1;
            }
        }
    }
    let accepted = log.iter().filter(|l| l.accepted).count();
    let path = out.join("capture.json");
    crate::calib_cli::write_file(&path, &serde_json::to_string_pretty(&log)?)?;
    println!(
        "{}: {accepted} of {} pairs accepted, {} rejected (log {})",
        out.display(),
        log.len(),
        log.len() - accepted,
        path.display()
    );
    Ok(())
}
