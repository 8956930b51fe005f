//! `egograsp-host detector`: render detector frames, train, export int8 with a card, and
//! evaluate a detector (recall at IoU 0.5, hand side, hand-free frames) on held-out renders
//! or labelled frames on disk.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Subcommand;
use egograsp_host::detect::{self, DetLogLine, DetTrainConfig, Source, net::DetConfig};

#[derive(Subcommand)]
pub enum DetectorCommand {
    /// Render detector frames as JPEG files with `boxes.json` (to look at, or as hand-free
    /// replay material with --hand-free).
    Render {
        #[arg(long)]
        out: PathBuf,
        #[arg(long, default_value_t = 32)]
        count: usize,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Photographs and textures (docs/backgrounds.md); the held-out fifth is used with
        /// --held-out, the other four fifths otherwise.
        #[arg(long)]
        backgrounds: Option<PathBuf>,
        #[arg(long)]
        held_out: bool,
        /// Share of the frames (0 to 1) with a table top under the hands.
        #[arg(long, default_value_t = 0.0, value_parser = crate::parse_share)]
        table: f64,
        /// Share of the one-hand frames (0 to 1) with the hand beyond the frame's edge, as
        /// `detector train --off-frame-share` draws them (to look at what training sees).
        #[arg(long, default_value_t = 0.0, value_parser = crate::parse_share)]
        off_frame_share: f64,
    },
    /// A hand-free replay clip (640x480 JPEG frames + clip.json): realistic-style scenes
    /// without a hand under a slowly panning head camera, for `egograsp run --replay` (no
    /// event may come out of it).
    HandFreeClip {
        #[arg(long)]
        out: PathBuf,
        #[arg(long, default_value_t = 60.0)]
        seconds: f64,
        #[arg(long, default_value_t = 15.0)]
        fps: f64,
        /// Seconds per scene.
        #[arg(long, default_value_t = 2.0)]
        shot_s: f64,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Photographs and textures; the held-out fifth is drawn (scenes training never saw).
        #[arg(long)]
        backgrounds: Option<PathBuf>,
        #[arg(long)]
        workers: Option<usize>,
    },
    /// Train a detector on rendered realistic-style frames.
    Train {
        #[arg(long)]
        out: PathBuf,
        /// det-s144 (192x144 input, a 4:3 frame; shipped since session 42), det-s120 (the same network on 160x120, shipped in sessions 36-41), det-s (on 160x128, the earlier files' layout) or det-tiny (tests). A file given to --init must be of the same layout (refused otherwise, unless --init-other-size): the shipped one is det-s144.
        #[arg(long, default_value = "det-s144")]
        net: String,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Frames rendered once, augmented at every draw.
        #[arg(long, default_value_t = 4000)]
        frames: usize,
        #[arg(long, default_value_t = 3000)]
        steps: usize,
        #[arg(long, default_value_t = 16)]
        batch: usize,
        #[arg(long, default_value_t = 2e-3)]
        lr: f64,
        #[arg(long, default_value_t = 200)]
        val_frames: usize,
        #[arg(long, default_value_t = 250)]
        val_every: usize,
        #[arg(long)]
        backgrounds: Option<PathBuf>,
        /// Start from this run's weights, or from an f32 export such as models/detector-f32.onnx
        /// (a fresh optimiser and learning-rate schedule).
        #[arg(long)]
        init: Option<PathBuf>,
        /// Rendering threads (default: every core).
        #[arg(long)]
        workers: Option<usize>,
        /// Share of the training frames (0 to 1) in the classic look (flat skin, procedural
        /// backdrop, no camera faults: the bundled clip's), the rest realistic.
        #[arg(long, default_value_t = 0.0, value_parser = crate::parse_share)]
        classic_share: f64,
        /// Share of the training frames (0 to 1) with a table top under the hands (the
        /// realistic style's `--table`); validation and test frames keep none.
        #[arg(long, default_value_t = 0.0, value_parser = crate::parse_share)]
        table: f64,
        /// Share of the training frames (0 to 1) without a hand: clutter, objects and
        /// skin-coloured things only, the negatives that teach the score what is not a hand;
        /// validation and test frames keep the default.
        #[arg(long, default_value_t = detect::frames::FrameMix::HAND_FREE_SHARE, value_parser = crate::parse_share)]
        hand_free_share: f64,
        /// Of the training frames with one hand, the share (0 to 1) whose hand is aimed just
        /// beyond the frame's left, right or top edge: the forearm, bare, sleeved or with a
        /// watch, enters the view without its hand, a negative for arms and arm-like clutter;
        /// validation and test frames keep none.
        #[arg(long, default_value_t = 0.0, value_parser = crate::parse_share)]
        off_frame_share: f64,
        /// Average these f32 exports of the same network with --init's (an f32 export) into the
        /// starting weights, a uniform model soup: FILE[,FILE...]. With --steps 0 and then
        /// `detector export`, the soup itself is the model.
        #[arg(long, value_delimiter = ',')]
        soup: Vec<PathBuf>,
        /// Learn box size and offset on every cell within this many cells of a hand's centre
        /// (weighted by the centre map's Gaussian, half weight off the centre), not only on the
        /// centre cell: a peak one cell off still gets its box right. 0: the centre only.
        #[arg(long, default_value_t = 0)]
        reg_radius: usize,
        /// --init's f32 file was made at another input size than --net's: carry its weights
        /// over (the network is fully convolutional; the batch norms are measured again on
        /// --net's frames). Without it a size mismatch is refused.
        #[arg(long)]
        init_other_size: bool,
        /// Add this weight x (1 - GIoU) of each hand's box at its centre to the L1 on size and
        /// offset: a centre error weighed against the box's size. 0: L1 alone.
        #[arg(long, default_value_t = 0.0)]
        giou_weight: f64,
        /// Weigh the box term (L1 on size and offset, plus the GIoU term) this many times
        /// against the centre maps' focal loss. 1: as every run before session 47.
        #[arg(long, default_value_t = 1.0)]
        reg_weight: f64,
        /// Measure the batch norms of --init's (and --soup's) weights on this many of the
        /// training frames (at most --frames).
        #[arg(long, default_value_t = detect::DEFAULT_BN_FRAMES)]
        bn_frames: usize,
        /// Also keep the weights every this many steps in OUT/snapshots/step-N/, each a run
        /// folder for `detector export --run`, so that one run's late weights can be averaged
        /// with --soup as separate runs' are (weight averaging along a run). 0: none.
        #[arg(long, default_value_t = 0)]
        snapshot_every: usize,
    },
    /// Export a run as `<out>-f32.onnx` and `<out>-int8.onnx` with cards and test figures.
    Export {
        #[arg(long)]
        run: PathBuf,
        #[arg(long, default_value = "models/detector")]
        out: PathBuf,
        #[arg(long, default_value_t = 64)]
        calibration_frames: usize,
        #[arg(long, default_value_t = 400)]
        test_frames: usize,
        #[arg(long)]
        workers: Option<usize>,
    },
    /// Score a detector: held-out renders (--synthetic N), labelled frames (--labelled DIR:
    /// `*_rgb.jpg` + `*_gt.json`, e.g. the GUN-71-style realistic validation set) or a folder
    /// of hand-free images (--hand-free DIR).
    Eval {
        #[arg(long, default_value = "models/detector-int8.onnx")]
        model: PathBuf,
        #[arg(long)]
        synthetic: Option<usize>,
        #[arg(long, default_value_t = detect::TEST_SEED)]
        seed: u64,
        #[arg(long)]
        backgrounds: Option<PathBuf>,
        #[arg(long)]
        labelled: Option<PathBuf>,
        #[arg(long)]
        hand_free: Option<PathBuf>,
        /// Scores to report at (comma-separated).
        #[arg(long, default_value = "0.5")]
        min_score: String,
        /// Write every frame with its labels and detections here (at the first --min-score).
        #[arg(long)]
        overlays: Option<PathBuf>,
        #[arg(long)]
        workers: Option<usize>,
        /// Record the figures in the model's card under this name (e.g. realval_gun71):
        /// `NAME.frames`, and `NAME.min_score_S.recall_iou50` and `.false_detection_share`
        /// for each score S.
        #[arg(long)]
        record_card: Option<String>,
        /// Score the hands the device takes up instead of the raw boxes: each box through
        /// this keypoint model, kept when its mean confidence reaches --refine-confidence,
        /// and replaced by the keypoints' bounding box.
        #[arg(long)]
        refine: Option<PathBuf>,
        /// The take-up confidence for --refine (the boards' min_takeup_confidence).
        #[arg(long, default_value_t = 0.55)]
        refine_confidence: f32,
        /// 1: the take-up frame's box; 2: the box of a second run on the keypoints' own
        /// square (the track's box on the next frame).
        #[arg(long, default_value_t = 1)]
        refine_passes: usize,
        /// With --refine: write every box through the keypoint model to this CSV (frame,
        /// score, left, confidence, box_iou, keypoint_box_iou, hand_free), at the first
        /// --min-score: what a board's min_score and min_takeup_confidence trade.
        #[arg(long)]
        takeups: Option<PathBuf>,
        /// Write every labelled hand to this CSV (frame, box, left, ignore, joints hidden by
        /// the object, the scenery or the forearm, best IoU of any box, best score at IoU 0.5
        /// and 0.3, the best box), at the first --min-score: where the misses are.
        #[arg(long)]
        hands: Option<PathBuf>,
        /// With --synthetic: draw the frames as a training run does (training photographs
        /// and textures, unaugmented) with this run folder's table share and frame mix; with
        /// --seed set to the run's seed these are its own training frames.
        #[arg(long)]
        as_run: Option<PathBuf>,
    },
}

fn workers(w: Option<usize>) -> usize {
    w.unwrap_or_else(|| std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1))
}

pub fn detector(cmd: DetectorCommand) -> Result<()> {
    match cmd {
        DetectorCommand::Render { out, count, seed, backgrounds, held_out, table, off_frame_share } => {
            let (train, held) = detect::load_assets(backgrounds.as_deref())?;
            let assets = if held_out { held } else { train };
            let assets = std::sync::Arc::new(egograsp_host::synth::look::Assets { table, ..(*assets).clone() });
            std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
            let mix = detect::frames::FrameMix { off_frame_share, ..Default::default() };
            let frames = detect::frames::render_frames(seed, 0, count, &assets, workers(None), mix);
            let mut labels = Vec::new();
            for (i, f) in frames.iter().enumerate() {
                let name = format!("{i:06}.jpg");
                let path = out.join(&name);
                f.rgb.save(&path).with_context(|| format!("writing {}", path.display()))?;
                labels.push(serde_json::json!({ "file": name, "hands": f.hands }));
            }
            let path = out.join("boxes.json");
            std::fs::write(&path, serde_json::to_string_pretty(&labels)?)
                .with_context(|| format!("writing {}", path.display()))?;
            println!("{} frames in {}", frames.len(), out.display());
        }
        DetectorCommand::HandFreeClip { out, seconds, fps, shot_s, seed, backgrounds, workers: w } => {
            if !(seconds > 0.0 && fps > 0.0 && shot_s > 0.0) {
                anyhow::bail!("--seconds, --fps and --shot-s must be positive");
            }
            let (_, held) = detect::load_assets(backgrounds.as_deref())?;
            let info = detect::frames::write_hand_free_clip(&out, seed, seconds, fps, shot_s, &held, workers(w))?;
            println!("{} hand-free frames ({seconds} s at {fps} fps) in {}", info.frames.len(), out.display());
        }
        DetectorCommand::Train {
            out,
            net,
            seed,
            frames,
            steps,
            batch,
            lr,
            val_frames,
            val_every,
            backgrounds,
            init,
            workers: w,
            classic_share,
            table,
            hand_free_share,
            off_frame_share,
            soup,
            reg_radius,
            init_other_size,
            giou_weight,
            reg_weight,
            bn_frames,
            snapshot_every,
        } => {
            let Some(net) = DetConfig::named(&net) else {
                anyhow::bail!("--net {net} is not one of det-s, det-s120, det-s144, det-tiny");
            };
            if !(giou_weight >= 0.0 && giou_weight.is_finite()) {
                anyhow::bail!("--giou-weight {giou_weight} must be 0 or more");
            }
            if !(reg_weight > 0.0 && reg_weight.is_finite()) {
                anyhow::bail!("--reg-weight {reg_weight} must be more than 0");
            }
            if frames == 0 || batch == 0 || val_every == 0 || bn_frames == 0 {
                anyhow::bail!("--frames, --batch, --val-every and --bn-frames must be at least 1");
            }
            if !soup.is_empty() && !init.as_deref().is_some_and(egograsp_host::train::is_onnx_init) {
                anyhow::bail!("--soup averages with --init's weights: pass --init FILE-f32.onnx");
            }
            let cfg = DetTrainConfig {
                net,
                seed,
                frames,
                steps,
                batch,
                learning_rate: lr,
                weight_decay: 1e-4,
                val_frames,
                val_every,
                backgrounds,
                init_from: init,
                classic_share,
                table,
                hand_free_share,
                off_frame_share,
                soup,
                reg_radius,
                init_other_size,
                giou_weight,
                reg_weight,
                bn_frames,
                snapshot_every,
            };
            let s = detect::train(&out, &cfg, workers(w), |line| match line {
                DetLogLine::Train { step, loss, heat_loss, reg_loss, images_per_sec, .. } if step % 50 == 0 => {
                    log::info!(
                        "step {step}: loss {loss:.4} (heat {heat_loss:.4}, box {reg_loss:.4}), {images_per_sec:.1} img/s"
                    )
                }
                DetLogLine::Val { step, scores } => log::info!(
                    "step {step}: validation recall@0.5 {:.3}, side {:.3}, hand-free frames with a box {}/{}",
                    scores.recall_iou50,
                    scores.side_accuracy,
                    scores.hand_free_frames_with_detection,
                    scores.hand_free_frames
                ),
                _ => {}
            })?;
            println!("{}", serde_json::to_string_pretty(&s)?);
        }
        DetectorCommand::Export { run, out, calibration_frames, test_frames, workers: w } => {
            let command = std::env::args().collect::<Vec<_>>().join(" ");
            let r = detect::export(&run, &out, calibration_frames, test_frames, workers(w), &command)?;
            println!("{}", serde_json::to_string_pretty(&r)?);
        }
        DetectorCommand::Eval {
            model,
            synthetic,
            seed,
            backgrounds,
            labelled,
            hand_free,
            min_score,
            overlays,
            workers: w,
            record_card,
            refine,
            refine_confidence,
            refine_passes,
            takeups,
            hands,
            as_run,
        } => {
            if takeups.is_some() && refine.is_none() {
                anyhow::bail!(
                    "--takeups lists the boxes that --refine takes through a keypoint model: give --refine MODEL"
                );
            }
            let refine = refine.map(|model| detect::Refine {
                model,
                min_confidence: refine_confidence,
                passes: refine_passes,
                takeups: None,
            });
            if let Some(name) = &record_card {
                egograsp_host::eval::check_record_name(name)?;
            }
            let source = match (synthetic, labelled, hand_free) {
                (Some(count), None, None) => match &as_run {
                    Some(run) => {
                        let c = detect::read_config(run)?;
                        let mix = c.frame_mix();
                        Source::Training {
                            seed,
                            count,
                            backgrounds: backgrounds.or(c.backgrounds),
                            table: c.table,
                            mix,
                        }
                    }
                    None => Source::Synthetic { seed, count, backgrounds },
                },
                (None, Some(d), None) => Source::Labelled(d),
                (None, None, Some(d)) => Source::HandFree(d),
                _ => anyhow::bail!("give exactly one of --synthetic N, --labelled DIR, --hand-free DIR"),
            };
            if as_run.is_some() && !matches!(source, Source::Training { .. }) {
                anyhow::bail!("--as-run draws renders as a training run does: give --synthetic N with it");
            }
            let mut out = Vec::new();
            for s in min_score.split(',') {
                let t: f32 = s.trim().parse().with_context(|| format!("--min-score: `{s}` is not a number"))?;
                if !(t > 0.0 && t < 1.0) {
                    anyhow::bail!("--min-score {t} must be between 0 and 1");
                }
                let dump = if out.is_empty() { overlays.as_deref() } else { None };
                let refine_here = refine
                    .clone()
                    .map(|r| detect::Refine { takeups: if out.is_empty() { takeups.clone() } else { None }, ..r });
                let outputs = detect::EvalOutputs {
                    overlays: dump,
                    refine: refine_here.as_ref(),
                    hands: if out.is_empty() { hands.as_deref() } else { None },
                };
                out.push(detect::evaluate_with_overlays(&model, &source, t, workers(w), &outputs)?);
            }
            if let Some(name) = &record_card {
                let card = egograsp_host::eval::record_in_card(&model, &detect::score_metrics(name, &out))?;
                eprintln!("recorded under `{name}` in {}", card.display());
            }
            println!("{}", serde_json::to_string_pretty(&out)?);
        }
    }
    Ok(())
}
