//! `egograsp-host`: the host tooling's command line.

use std::path::PathBuf;

mod annotate_cli;
mod annotate_rounds;
mod calib_cli;
mod capture_cli;
mod detect_cli;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use egograsp_host::synth::run::{SceneKind, SynthOptions, contact_sheet, synth};
use egograsp_host::synth::scene::Visibility;

#[derive(Parser)]
#[command(name = "egograsp-host", version = egograsp::build_info::VERSION,
          long_version = egograsp::build_info::long_version(), about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// ArUco markers in an image: detection and per-marker pose.
    Aruco {
        #[command(subcommand)]
        command: calib_cli::ArucoCommand,
    },
    /// The calibration cube: its pose in an image, a new cube file.
    Cube {
        #[command(subcommand)]
        command: calib_cli::CubeCommand,
    },
    /// Recording the paper's pairs from V4L2 cameras or image folders, with the onion-skin
    /// aid and the stillness check.
    Capture {
        #[command(subcommand)]
        command: capture_cli::CaptureCommand,
    },
    /// 3-D annotation by fitting the hand model to keypoints from calibrated views.
    Annotate {
        #[command(subcommand)]
        command: annotate_cli::AnnotateCommand,
    },
    /// Flat calibration boards (ArUco grid, ChArUco): a new board file, a printable sheet.
    Board {
        #[command(subcommand)]
        command: calib_cli::BoardCommand,
    },
    /// Camera calibration: intrinsics from target views, a rig from a session, benchmarks.
    Calib {
        #[command(subcommand)]
        command: calib_cli::CalibCommand,
    },
    /// The full-frame hand detector: render frames, train, export int8, evaluate.
    Detector {
        #[command(subcommand)]
        command: detect_cli::DetectorCommand,
    },
    /// Print the Feix 33 taxonomy with its Cutkosky 17 mapping.
    Taxonomy,
    /// Print the canonical joint order.
    Joints,
    /// Render a synthetic dataset (Ego-Siam format) with the synthetic capture rig.
    Synth {
        #[arg(long, value_enum)]
        scene: SceneKind,
        /// Number of frames (pairs count as one frame).
        #[arg(long)]
        count: usize,
        /// Output folder (created; files in it are replaced).
        #[arg(long)]
        out: PathBuf,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Image size, WxH.
        #[arg(long, default_value = "256x256", value_parser = parse_size)]
        size: (u32, u32),
        /// Also write DIR/preview.png, a contact sheet of the first frames.
        #[arg(long)]
        preview: bool,
        /// A folder of PNG/JPEG images used as backdrops (one picked per frame), instead of
        /// the green screen and procedural clutter; with `--style realistic`, the style's
        /// photographs and textures.
        #[arg(long)]
        backgrounds: Option<PathBuf>,
        /// The look of hand crops (pairs, grasps), as for `train`.
        #[arg(long, value_enum, default_value_t = egograsp_host::train::sample::Style::Classic)]
        style: egograsp_host::train::sample::Style,
        /// Parts of the realistic style to leave out, comma-separated (views, skin, light, arm,
        /// scene, camera, shape): the ablation of docs/models.md.
        #[arg(long, default_value = "", value_parser = parse_omit)]
        style_omit: egograsp_host::synth::look::LookOmit,
        /// Share of hands (0 to 1) in the realistic style whose skin is overlaid with a random
        /// material or checker (texture randomisation; docs/models.md).
        #[arg(long, default_value_t = 0.0, value_parser = parse_share)]
        hand_texture: f64,
        /// Share of realistic-style scenes (0 to 1) with a work surface under the hands: a
        /// textured plane seen from a head bent over a desk (docs/models.md).
        #[arg(long, default_value_t = 0.0, value_parser = parse_share)]
        table: f64,
        #[command(flatten)]
        posture: PostureArgs,
    },
    /// Render a 640x480 replay clip with a scripted grasp timeline (frames + clip.json).
    Clip {
        #[arg(long)]
        out: PathBuf,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        #[arg(long, default_value_t = 10.0)]
        fps: f64,
        /// Feix numbers of the grasps to script, in order.
        #[arg(long, value_delimiter = ',', default_value = "1,9,22")]
        grasps: Vec<u8>,
        /// Seconds each grasp is held.
        #[arg(long, default_value_t = 2.0)]
        hold: f64,
        /// The frames' look: classic (the bundled clip's) or realistic (the training style,
        /// with the world of a still head camera: one photograph, light and camera for the clip).
        #[arg(long, value_enum, default_value_t = egograsp_host::train::sample::Style::Classic)]
        style: egograsp_host::train::sample::Style,
        /// Photographs and textures for the realistic style; the clip draws from the fifth the
        /// detector never trains on (docs/detector.md).
        #[arg(long)]
        backgrounds: Option<PathBuf>,
    },
    /// Datasets: validation and statistics.
    Dataset {
        #[command(subcommand)]
        command: DatasetCommand,
    },
    /// Train the keypoint network on synthetic pairs (resumes from OUT's checkpoint).
    Train {
        /// Network configuration: paper, edge, edge96, edge96s (edge96 with skip connections), tiny or tiny-skips.
        #[arg(long, default_value = "edge")]
        config: String,
        #[arg(long, value_enum, default_value = "pairs")]
        mode: egograsp_host::train::Mode,
        #[arg(long, default_value_t = 20_000)]
        steps: usize,
        /// Pairs per step (every mode then sees twice as many images).
        #[arg(long, default_value_t = 8)]
        pairs_per_step: usize,
        #[arg(long, default_value_t = 2e-3)]
        lr: f64,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Distinct training pairs; 0 renders a fresh pair for every sample.
        #[arg(long, default_value_t = 0)]
        train_pairs: u64,
        /// Folder of background images for green-screen keying (PNG/JPEG).
        #[arg(long)]
        backgrounds: Option<PathBuf>,
        /// Augmentation: standard (the paper's), light (a final annealing stage) or none.
        #[arg(long, value_enum, default_value_t = egograsp_host::train::sample::AugmentLevel::Standard)]
        augment: egograsp_host::train::sample::AugmentLevel,
        /// The same as `--augment none`.
        #[arg(long, conflicts_with = "augment")]
        no_augment: bool,
        /// Share of crops (0 to 1) passed through a random convolution (RandConv, a
        /// domain-generalisation augmentation; docs/models.md); needs augmentation on.
        #[arg(long, default_value_t = 0.0, value_parser = parse_share)]
        randconv: f64,
        /// Share of crops (0 to 1) with one rectangle randomly erased (random erasing, filled
        /// with noise or a patch of a --backgrounds photograph; docs/models.md); needs
        /// augmentation on.
        #[arg(long, default_value_t = 0.0, value_parser = parse_share)]
        erase: f64,
        /// Share of crops (0 to 1) whose image is made to end near the hand (black beyond a
        /// square 1.2-1.6x the hand's extent), as in GANerated-style crops and at the frame's
        /// border; needs augmentation on.
        #[arg(long, default_value_t = 0.0, value_parser = parse_share)]
        image_edge: f64,
        /// Probability (0 to 1), per step and per each of the first two encoder stages, of
        /// MixStyle there: each image's per-channel feature statistics mixed with another
        /// image's of the batch (a domain-generalisation method; training only, the exported
        /// graph is unchanged; docs/models.md).
        #[arg(long, default_value_t = 0.0, value_parser = parse_share)]
        mixstyle: f64,
        /// Probability (0 to 1), per step and per each of the first two encoder stages where
        /// MixStyle is not drawn, of DSU there: each image's per-channel feature mean and
        /// deviation moved by Gaussian noise scaled by their spread over the batch, styles
        /// beyond the batch's (training only; docs/models.md).
        #[arg(long, default_value_t = 0.0, value_parser = parse_share)]
        dsu: f64,
        /// The synthetic images' look: classic (the test split's), realistic (organic skin,
        /// photographs behind the hand from --backgrounds, rich light, camera faults) or mixed.
        #[arg(long, value_enum, default_value_t = egograsp_host::train::sample::Style::Classic)]
        style: egograsp_host::train::sample::Style,
        /// Parts of the realistic style to leave out, comma-separated (views, skin, light, arm,
        /// scene, camera, shape): the ablation of docs/models.md.
        #[arg(long, default_value = "", value_parser = parse_omit)]
        style_omit: egograsp_host::synth::look::LookOmit,
        /// Share of hands (0 to 1) in the realistic style whose skin is overlaid with a random
        /// material or checker (texture randomisation; docs/models.md).
        #[arg(long, default_value_t = 0.0, value_parser = parse_share)]
        hand_texture: f64,
        /// Share of realistic-style scenes (0 to 1) with a work surface under the hands: a
        /// textured plane seen from a head bent over a desk (docs/models.md).
        #[arg(long, default_value_t = 0.0, value_parser = parse_share)]
        table: f64,
        #[command(flatten)]
        posture: PostureArgs,
        #[arg(long, default_value_t = 250)]
        val_every: usize,
        #[arg(long, default_value_t = 64)]
        val_pairs: usize,
        /// Data worker threads.
        #[arg(long, default_value_t = 1)]
        workers: usize,
        /// Checkpoint folder (config.json, model.bpk, optimizer.bpk, state.json, metrics.jsonl, plots).
        #[arg(long)]
        out: PathBuf,
        /// Start from these weights (fine-tuning: fresh optimiser and schedule): a checkpoint
        /// folder, or an f32 ONNX file that `export` wrote, e.g. models/edge-f32.onnx.
        #[arg(long)]
        init: Option<PathBuf>,
        /// Average these f32 exports of the same network with --init's (an f32 ONNX file) into
        /// the starting weights, a uniform model soup: FILE[,FILE...]. With --steps 0 and then
        /// `export`, the soup itself is the model.
        #[arg(long, value_delimiter = ',')]
        soup: Vec<PathBuf>,
        /// With --soup: how many files --init counts as in the average (default 1). A soup
        /// that `export` wrote, given as --init with the number of its ingredients, gives with
        /// new runs the uniform soup of all of them without the ingredients' files.
        #[arg(long)]
        init_weight: Option<f64>,
        /// cpu (Flex backend) or gpu (CUDA GPU 0; needs a build with `--features gpu`).
        #[arg(long, value_enum, default_value = "cpu")]
        device: egograsp_host::train::Compute,
        /// Datasets on disk to train on: SPEC[,SPEC...], SPEC = egosiam:DIR | ganerated:DIR |
        /// freihand:DIR, with an optional weight (SPEC@0.3). Ego-Siam pairs train in pairs;
        /// sets without pairs in single mode within the same run; left hands are mirrored.
        #[arg(long)]
        data: Option<String>,
        /// With --data: the share of pair slots rendered synthetic (0 to 1).
        #[arg(long, default_value_t = 0.0)]
        synthetic_share: f64,
        /// With --data: the share of each dataset's sequences held out for validation
        /// (default 0.1, or 0 with --val-data; 0 and no --val-data: synthetic validation pairs).
        #[arg(long)]
        val_share: Option<f64>,
        /// Validation-only datasets (same SPEC form); refused if they share an image with the
        /// training data.
        #[arg(long)]
        val_data: Option<String>,
    },
    /// Loader benchmark: samples per second of the data pipeline (decode, crop, augment) with
    /// 1 and 2 workers, beside the training step's rate on the same batches.
    DataBench {
        /// The datasets, as `train --data`.
        #[arg(long)]
        data: String,
        #[arg(long, default_value = "edge")]
        config: String,
        #[arg(long, default_value_t = 8)]
        pairs_per_step: usize,
        /// Batches timed per worker count (after two of warm-up).
        #[arg(long, default_value_t = 40)]
        steps: usize,
        /// Training steps timed (median reported).
        #[arg(long, default_value_t = 10)]
        train_steps: usize,
        #[arg(long, default_value = "1,2")]
        workers: String,
        /// Folder of background images for green-screen keying.
        #[arg(long)]
        backgrounds: Option<PathBuf>,
        #[arg(long)]
        json: bool,
    },
    /// The paper's ablation: modes pairs, random-pairs and single at one equal budget; writes
    /// OUT/ablation.png (validation PCK against steps) and OUT/ablation.json.
    Ablation {
        #[arg(long, default_value = "tiny")]
        config: String,
        #[arg(long, default_value_t = 800)]
        steps: usize,
        #[arg(long, default_value_t = 50)]
        val_every: usize,
        #[arg(long, default_value_t = 64)]
        val_pairs: usize,
        /// With-object PCK at 5 px (of the input) that "steps to target" refers to.
        #[arg(long, default_value_t = 0.3)]
        target_pck: f32,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        #[arg(long)]
        out: PathBuf,
        /// cpu or gpu, as for `train`.
        #[arg(long, value_enum, default_value = "cpu")]
        device: egograsp_host::train::Compute,
    },
    /// Validation figures of checkpoints (burn forward pass) on synthetic pairs of one seed,
    /// clean or augmented: one JSON line per checkpoint. With `--augment standard` it
    /// measures robustness to clutter, occluders and crop jitter.
    Validate {
        #[arg(required = true)]
        checkpoints: Vec<PathBuf>,
        #[arg(long, value_enum, default_value_t = egograsp_host::train::sample::AugmentLevel::None)]
        augment: egograsp_host::train::sample::AugmentLevel,
        /// Folder of background images for green-screen keying (PNG/JPEG).
        #[arg(long)]
        backgrounds: Option<PathBuf>,
        #[arg(long, default_value_t = 128)]
        pairs: usize,
        /// Render seed of the pairs (default: the test split's, which no training run uses).
        #[arg(long, default_value_t = egograsp_host::train::export::TEST_SEED)]
        seed: u64,
    },
    /// Export a checkpoint to ONNX (f32 and int8) with model cards.
    Export {
        /// Checkpoint folder written by `train`.
        checkpoint: PathBuf,
        /// Output prefix: writes PREFIX-f32.onnx, PREFIX-int8.onnx and their .json cards.
        #[arg(long)]
        out: PathBuf,
        /// Calibration images for the int8 ranges (synthetic, a seed of their own).
        #[arg(long, default_value_t = 64)]
        calibration_images: usize,
        /// Synthetic test frames (256x256 crops, another seed) whose metrics go into the cards.
        #[arg(long, default_value_t = 256)]
        test_frames: usize,
        /// Nodes of the export IR to leave in f32 in the int8 graph (mixed precision), e.g.
        /// 0,2: layers where tract's int8 convolution is slower than its f32 one on the
        /// target CPU (`egograsp bench --models A,B --profile` tells). An invalid index is
        /// refused with the list of candidates.
        #[arg(long, value_delimiter = ',')]
        float_nodes: Vec<usize>,
    },
    /// Evaluate a keypoint model (ONNX through tract, the device's code) on a dataset.
    Eval {
        #[arg(long)]
        model: PathBuf,
        /// KIND:DIR with KIND one of egosiam, ganerated, egodexter, freihand, gun71; or
        /// synth:SEED:COUNT[:SIZE].
        #[arg(long)]
        dataset: String,
        /// noObject or withObject (synth, egosiam, ganerated).
        #[arg(long, value_enum)]
        subset: Option<egograsp_host::eval::Subset>,
        /// Print the whole report as JSON.
        #[arg(long)]
        json: bool,
        /// Write the 2-D PCK curve as a PNG.
        #[arg(long)]
        plot: Option<PathBuf>,
        /// Write one JSON line per scored frame (errors, predicted and labelled joints).
        #[arg(long)]
        frames_out: Option<PathBuf>,
        /// Also write the figures into the model's card as `NAME.SUBSET.auc_2d_0_30px` and
        /// so on (SUBSET: with_object, no_object or all), keeping the rest of the card.
        #[arg(long, value_name = "NAME")]
        record_card: Option<String>,
        /// Scale the labels' crop square by this about its centre (1: the training framing):
        /// how much the model depends on framing; not with --record-card.
        #[arg(long, default_value_t = 1.0)]
        crop_scale: f32,
    },
    /// Grasp classifier: train on synthetic grasps, or evaluate with a keypoint model.
    Grasp {
        #[command(subcommand)]
        command: GraspCommand,
    },
    /// A contact sheet of augmented training samples.
    AugmentPreview {
        #[arg(long, default_value_t = 1)]
        seed: u64,
        #[arg(long)]
        backgrounds: Option<PathBuf>,
        /// The synthetic images' look, as for `train`.
        #[arg(long, value_enum, default_value_t = egograsp_host::train::sample::Style::Classic)]
        style: egograsp_host::train::sample::Style,
        /// Parts of the realistic style to leave out, comma-separated (views, skin, light, arm,
        /// scene, camera, shape): the ablation of docs/models.md.
        #[arg(long, default_value = "", value_parser = parse_omit)]
        style_omit: egograsp_host::synth::look::LookOmit,
        /// Share of hands (0 to 1) in the realistic style whose skin is overlaid with a random
        /// material or checker (texture randomisation; docs/models.md).
        #[arg(long, default_value_t = 0.0, value_parser = parse_share)]
        hand_texture: f64,
        /// Share of realistic-style scenes (0 to 1) with a work surface under the hands: a
        /// textured plane seen from a head bent over a desk (docs/models.md).
        #[arg(long, default_value_t = 0.0, value_parser = parse_share)]
        table: f64,
        #[command(flatten)]
        posture: PostureArgs,
        /// The augmentation level, as for `train`.
        #[arg(long, value_enum, default_value_t = egograsp_host::train::sample::AugmentLevel::Standard)]
        augment: egograsp_host::train::sample::AugmentLevel,
        /// Share of crops passed through a random convolution, as for `train`.
        #[arg(long, default_value_t = 0.0, value_parser = parse_share)]
        randconv: f64,
        /// Share of crops (0 to 1) with one rectangle randomly erased (random erasing, filled
        /// with noise or a patch of a --backgrounds photograph; docs/models.md); needs
        /// augmentation on.
        #[arg(long, default_value_t = 0.0, value_parser = parse_share)]
        erase: f64,
        /// Share of crops (0 to 1) whose image is made to end near the hand (black beyond a
        /// square 1.2-1.6x the hand's extent), as in GANerated-style crops and at the frame's
        /// border; needs augmentation on.
        #[arg(long, default_value_t = 0.0, value_parser = parse_share)]
        image_edge: f64,
        #[arg(long)]
        out: PathBuf,
    },
    /// Rendering speed of the synthetic rig on one thread (medians).
    SynthBench {
        #[arg(long, default_value_t = 31)]
        runs: usize,
    },
}

#[derive(Subcommand)]
enum GraspCommand {
    /// Train the 3-layer MLP; writes OUT.onnx, OUT.json (card) and OUT-confusion.png.
    Train {
        #[arg(long, value_enum, default_value = "feix33")]
        taxonomy: TaxonomyArg,
        #[arg(long)]
        out: PathBuf,
        #[arg(long, default_value_t = 33_000)]
        samples: usize,
        #[arg(long, default_value_t = 3000)]
        steps: usize,
        /// Gaussian noise (mm per coordinate) added to the training joints.
        #[arg(long, default_value_t = 8.0)]
        noise_mm: f32,
        /// σ (radians) of the jitter on every joint angle of the ground-truth poses, before the
        /// grip closes on the object; the rig renders its frames with 0.06.
        #[arg(long, default_value_t = egograsp_host::synth::grasps::THETA_JITTER_RAD)]
        theta_jitter: f64,
        /// Give each ground-truth pose's hand a build of its own (palm length and width,
        /// fingertip segment; `HandShape::sample`) instead of the base hand's.
        #[arg(long)]
        builds: bool,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Also learn from this keypoint model's own poses on rendered grasp frames
        /// (--model-share of every batch), so the classifier knows the model's errors. Several
        /// models, comma-separated, pool their poses of the same frames; the held-out figure is
        /// the first model's, the one the classifier is paired with.
        #[arg(long, value_delimiter = ',')]
        from_model: Vec<PathBuf>,
        /// Share of every batch taken from --from-model's poses (0 to 1).
        #[arg(long, default_value_t = 0.8)]
        model_share: f32,
        /// Width of the MLP's two hidden layers.
        #[arg(long, default_value_t = 512)]
        hidden: usize,
        /// Rendered frames for --from-model (synthetic seed 77; 80 % train, 20 % held out).
        #[arg(long, default_value_t = 4000)]
        frames: u64,
    },
    /// Keypoint model + classifier on labelled frames: 33- and 17-class accuracy.
    Eval {
        /// The keypoint model (not needed with `--poses labels`).
        #[arg(long, required_unless_present_any = ["poses"])]
        model: Option<PathBuf>,
        #[arg(long)]
        classifier: PathBuf,
        /// gun71:DIR, egosiam:DIR or synth:SEED:COUNT[:SIZE] (any KIND:DIR with grasp labels).
        #[arg(long)]
        dataset: String,
        #[arg(long)]
        json: bool,
        /// Write the confusion matrix as a PNG.
        #[arg(long)]
        confusion: Option<PathBuf>,
        /// Find every frame's hand with this detector (the device's way), labelled or not.
        /// Without it, frames with labelled joints are cropped on their labels and the others
        /// go through the keypoint model's window search.
        #[arg(long)]
        detector: Option<PathBuf>,
        /// The detector's take-up score (default: the shipped boards' `min_score`).
        #[arg(long, default_value_t = egograsp::board::DEFAULT_TAKEUP_SCORE)]
        min_score: f32,
        /// `labels`: classify the frames' labelled 3-D joints (no keypoint model): the
        /// classifier's figure with a perfect pose.
        #[arg(long, value_enum, default_value = "model")]
        poses: egograsp_host::eval::PoseSource,
        /// Also write the figures into the classifier's card as `NAME.accuracy_33` and so on,
        /// keeping the rest of the card.
        #[arg(long, value_name = "NAME")]
        record_card: Option<String>,
    },
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum TaxonomyArg {
    Feix33,
    Cutkosky17,
}

#[derive(Subcommand)]
enum DatasetCommand {
    /// Validate a dataset folder (Ego-Siam, GANerated, EgoDexter, FreiHAND or GUN-71; the
    /// format is recognised from the layout) and print its statistics.
    Check {
        dir: PathBuf,
        /// The format, where recognising it from the layout is not wanted.
        #[arg(long)]
        kind: Option<String>,
        /// Print the statistics as JSON (public formats).
        #[arg(long)]
        json: bool,
    },
}

pub(crate) fn parse_size(s: &str) -> Result<(u32, u32), String> {
    let (w, h) = s.split_once(['x', 'X']).ok_or_else(|| format!("`{s}` is not WxH, e.g. 256x256"))?;
    let parse = |v: &str| v.trim().parse::<u32>().map_err(|_| format!("`{s}` is not WxH, e.g. 256x256"));
    let (w, h) = (parse(w)?, parse(h)?);
    if !(16..=4096).contains(&w) || !(16..=4096).contains(&h) {
        return Err(format!("`{s}`: width and height must be in 16..=4096"));
    }
    Ok((w, h))
}

/// `--backgrounds DIR`: the keying backgrounds, none without the option.
fn backgrounds_arg(dir: Option<&std::path::Path>) -> Result<std::sync::Arc<Vec<image::RgbImage>>> {
    Ok(std::sync::Arc::new(match dir {
        Some(d) => egograsp_host::train::sample::load_backgrounds(d)?,
        None => Vec::new(),
    }))
}

/// `--backgrounds DIR` for a run that may render the realistic style: the keying backgrounds
/// and the same images as the style's photographs and textures (split by file name).
pub(crate) fn backgrounds_and_assets(
    dir: Option<&std::path::Path>,
) -> Result<(std::sync::Arc<Vec<image::RgbImage>>, std::sync::Arc<egograsp_host::synth::look::Assets>)> {
    backgrounds_and_assets_omitting(
        dir,
        egograsp_host::synth::look::LookOmit::default(),
        0.0,
        0.0,
        PostureArgs::default(),
    )
}

/// Posture variety (docs/models.md, "Posture variety"), shared by `synth`, `train` and
/// `augment-preview`.
#[derive(clap::Args, Debug, Clone, Copy, Default)]
struct PostureArgs {
    /// Share of scenes (0 to 1) whose posture is a blend of two grasps plus jitter
    /// (`--posture-sigma`) instead of one of the rig's 33.
    #[arg(long, default_value_t = 0.0, value_parser = parse_share)]
    posture: f64,
    /// Joint-angle jitter (rad, 0 to 1) of the scenes `--posture` varies, on top of the
    /// blend of two grasps (default 0.15).
    #[arg(long, value_parser = parse_share)]
    posture_sigma: Option<f64>,
}

/// `backgrounds_and_assets` with parts of the realistic style left out (`--style-omit`) and
/// a share of hands texture-randomised (`--hand-texture`).
fn backgrounds_and_assets_omitting(
    dir: Option<&std::path::Path>,
    omit: egograsp_host::synth::look::LookOmit,
    hand_texture: f64,
    table: f64,
    posture: PostureArgs,
) -> Result<(std::sync::Arc<Vec<image::RgbImage>>, std::sync::Arc<egograsp_host::synth::look::Assets>)> {
    let named = match dir {
        Some(d) => egograsp_host::train::sample::load_named_backgrounds(d)?,
        None => Vec::new(),
    };
    let all = named.iter().map(|(_, img)| img.clone()).collect();
    let mut assets = egograsp_host::synth::look::Assets::from_named(named);
    assets.omit = omit;
    assets.hand_texture = hand_texture;
    assets.table = table;
    (assets.posture, assets.posture_sigma_rad) = (posture.posture, posture.posture_sigma);
    Ok((std::sync::Arc::new(all), std::sync::Arc::new(assets)))
}

/// A share between 0 and 1, for clap (the flag's name is in clap's own error line).
fn parse_share(text: &str) -> std::result::Result<f64, String> {
    let v: f64 = text.parse().map_err(|_| format!("`{text}` is not a number"))?;
    if (0.0..=1.0).contains(&v) { Ok(v) } else { Err(format!("{v} is not between 0 and 1")) }
}

/// The share of crops an augmentation option (`--randconv`, `--erase`) asks for, refused when
/// augmentation is off: it would silently do nothing.
fn augmentation_share(flag: &str, share: f64, level: egograsp_host::train::sample::AugmentLevel) -> Result<f64> {
    if share > 0.0 && level == egograsp_host::train::sample::AugmentLevel::None {
        anyhow::bail!("{flag} is an augmentation: it needs --augment light or standard");
    }
    Ok(share)
}

fn parse_omit(list: &str) -> std::result::Result<egograsp_host::synth::look::LookOmit, String> {
    egograsp_host::synth::look::LookOmit::parse(list)
}

fn main() -> std::process::ExitCode {
    env_logger::Builder::from_env(env_logger::Env::default().default_filter_or("info")).init();
    match run(Cli::parse()) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("egograsp-host: error: {}", error_chain(&e));
            std::process::ExitCode::FAILURE
        }
    }
}

/// The whole chain, so that a file named in a context keeps its cause, but each cause only
/// once: the library errors already say their source (`"{path}: {source}"`), and anyhow's
/// `{:#}` would repeat it ("...: No such file or directory (os error 2): No such file or
/// directory (os error 2)").
fn error_chain(e: &anyhow::Error) -> String {
    let mut out = String::new();
    for cause in e.chain() {
        let text = cause.to_string();
        // A source its parent already named sits at the parent's end.
        if out.ends_with(&text) {
            continue;
        }
        if !out.is_empty() {
            out.push_str(": ");
        }
        out.push_str(&text);
    }
    out
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Aruco { command } => calib_cli::aruco(command)?,
        Command::Cube { command } => calib_cli::cube(command)?,
        Command::Board { command } => calib_cli::board(command)?,
        Command::Annotate { command } => annotate_cli::annotate(command)?,
        Command::Capture { command } => capture_cli::capture(command)?,
        Command::Detector { command } => detect_cli::detector(command)?,
        Command::Calib { command } => calib_cli::calib(command)?,
        Command::Taxonomy => print!("{}", egograsp_host::tables::taxonomy_table()),
        Command::Joints => print!("{}", egograsp_host::tables::joint_table()),
        Command::Synth {
            scene,
            count,
            out,
            seed,
            size,
            preview,
            backgrounds,
            style,
            style_omit,
            hand_texture,
            table,
            posture,
        } => {
            if count == 0 {
                anyhow::bail!("--count must be at least 1");
            }
            let (bgs, assets) =
                backgrounds_and_assets_omitting(backgrounds.as_deref(), style_omit, hand_texture, table, posture)?;
            let backgrounds = bgs.iter().cloned().map(std::sync::Arc::new).collect();
            let opts = SynthOptions {
                scene,
                count,
                out: out.clone(),
                seed,
                width: size.0,
                height: size.1,
                backgrounds,
                style,
                assets,
            };
            let bar = indicatif::ProgressBar::new(count as u64);
            bar.set_style(
                indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} frames {per_sec} eta {eta}")
                    .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
            );
            let start = std::time::Instant::now();
            synth(&opts, &|| bar.inc(1))?;
            bar.finish_and_clear();
            if preview {
                contact_sheet(&opts, &out.join("preview.png"))?;
            }
            println!(
                "wrote {count} {} frames to {} in {:.1} s",
                scene.name(),
                out.display(),
                start.elapsed().as_secs_f64()
            );
        }
        Command::Clip { out, seed, fps, grasps, hold, style, backgrounds } => {
            use egograsp_host::train::sample::Style;
            let held = match style {
                Style::Classic => None,
                Style::Realistic => Some(egograsp_host::detect::load_assets(backgrounds.as_deref())?.1),
                Style::Mixed => anyhow::bail!("--style mixed: a clip is classic or realistic"),
            };
            let holds = grasps
                .iter()
                .map(|&n| egograsp::taxonomy::Feix::new(n).map_err(|e| anyhow::anyhow!("--grasps: {e}")))
                .collect::<Result<Vec<_>>>()?;
            let script = egograsp_host::synth::clip::default_script(&holds, hold);
            let info = egograsp_host::synth::clip::write_clip(&out, seed, &script, fps, 640, 480, held.as_deref())?;
            println!("wrote {} frames ({} scripted events) to {}", info.frames.len(), info.events.len(), out.display());
        }
        Command::Dataset { command: DatasetCommand::Check { dir, kind, json } } => {
            use egograsp_host::dataset::Kind;
            let kind = match kind {
                Some(k) => Kind::parse(&k).ok_or_else(|| {
                    anyhow::anyhow!("--kind `{k}`: not one of egosiam, ganerated, egodexter, freihand, gun71")
                })?,
                None => egograsp_host::dataset::detect(&dir)?,
            };
            if kind != Kind::EgoSiam {
                let s = egograsp_host::dataset::check_public(kind, &dir)?;
                if json {
                    println!("{}", serde_json::to_string_pretty(&s)?);
                    return Ok(());
                }
                println!("{}: {} ({} images)", dir.display(), kind.name(), s.images);
                let sizes: Vec<String> = s.sizes.iter().map(|(k, n)| format!("{k} x{n}")).collect();
                println!("image sizes: {}", sizes.join(", "));
                println!("with object: {}  without: {}  left hands: {}", s.with_object, s.without_object, s.left_hands);
                println!(
                    "labelled joints per image: {:.1} (2-D), {:.1} (3-D); {:.1} % of the 2-D labels outside the image",
                    s.joints_2d_per_image,
                    s.joints_3d_per_image,
                    100.0 * s.outside_image
                );
                if !s.per_class.is_empty() {
                    let feix = s.per_class.iter().filter(|&(&c, _)| c <= 33).map(|(_, n)| n).sum::<usize>();
                    println!("grasp classes present: {} ({} images in Feix's 33)", s.per_class.len(), feix);
                }
                if s.undecodable.is_empty() {
                    println!("every image decodes");
                } else {
                    println!("{} images do not decode (evaluation skips and counts them):", s.undecodable.len());
                    for e in s.undecodable.iter().take(5) {
                        println!("  {e}");
                    }
                }
                return Ok(());
            }
            let ds = egograsp_host::dataset::egosiam::read(&dir)?;
            let mut per_class = [0usize; egograsp::taxonomy::NUM_FEIX];
            // [visible, behind the object, behind the hand, all] over every view, then per view.
            let mut counts: std::collections::BTreeMap<String, [usize; 4]> = Default::default();
            for f in &ds.frames {
                // 0: a frame without a grasp label (an annotated capture).
                if let Some(c) = usize::from(f.feix).checked_sub(1).and_then(|i| per_class.get_mut(i)) {
                    *c += 1;
                }
                for (name, v) in &f.views {
                    for vis in &v.visibility {
                        for key in ["", name.as_str()] {
                            let c = counts.entry(key.to_string()).or_default();
                            c[3] += 1;
                            match vis {
                                Visibility::Visible => c[0] += 1,
                                Visibility::OccludedByObject => c[1] += 1,
                                Visibility::OccludedByHand => c[2] += 1,
                                Visibility::OutOfView => {}
                            }
                        }
                    }
                }
            }
            println!("{}: egosiam v{} scene {} seed {}", dir.display(), ds.info.version, ds.info.scene, ds.info.seed);
            println!("frames: {}  size: {}x{}", ds.frames.len(), ds.info.width, ds.info.height);
            for (name, c) in &counts {
                let pct = |n: usize| 100.0 * n as f64 / c[3].max(1) as f64;
                let label = if name.is_empty() { "joints".to_string() } else { format!("  {name} views") };
                println!(
                    "{label}: {:.1} % visible, {:.1} % behind the object, {:.1} % behind the hand",
                    pct(c[0]),
                    pct(c[1]),
                    pct(c[2])
                );
            }
            let used = per_class.iter().filter(|&&n| n > 0).count();
            println!("grasp types present: {used} of 33");
        }
        Command::Train {
            config,
            mode,
            steps,
            pairs_per_step,
            lr,
            seed,
            train_pairs,
            backgrounds,
            augment,
            no_augment,
            randconv,
            erase,
            image_edge,
            mixstyle,
            dsu,
            style,
            style_omit,
            hand_texture,
            table,
            posture,
            val_every,
            val_pairs,
            workers,
            out,
            init,
            soup,
            init_weight,
            device,
            data,
            synthetic_share,
            val_share,
            val_data,
        } => {
            use egograsp_host::train::{self, LogLine, TrainConfig, model::NetConfig};
            train::set_compute(device)?;
            if !(0.0..=1.0).contains(&synthetic_share) {
                anyhow::bail!("--synthetic-share must be between 0 and 1, not {synthetic_share}");
            }
            if data.is_none() && (val_data.is_some() || val_share.is_some() || synthetic_share > 0.0) {
                anyhow::bail!("--val-data, --val-share and --synthetic-share need --data");
            }
            let net = NetConfig::named(&config)
                .ok_or_else(|| anyhow::anyhow!("--config `{config}` is not one of {}", NetConfig::NAMES.join(", ")))?;
            let mut cfg = TrainConfig::new(net, mode, steps, seed);
            cfg.pairs_per_step = pairs_per_step;
            cfg.learning_rate = lr;
            cfg.train_pairs = train_pairs;
            cfg.augment = if no_augment { egograsp_host::train::sample::AugmentLevel::None } else { augment };
            cfg.randconv = augmentation_share("--randconv", randconv, cfg.augment)?;
            cfg.erase = augmentation_share("--erase", erase, cfg.augment)?;
            cfg.image_edge = augmentation_share("--image-edge", image_edge, cfg.augment)?;
            if mixstyle + dsu > 1.0 {
                anyhow::bail!("--mixstyle {mixstyle} and --dsu {dsu} share one draw per stage: together at most 1");
            }
            cfg.mixstyle = mixstyle;
            cfg.dsu = dsu;
            cfg.val_every = val_every;
            cfg.checkpoint_every = val_every;
            cfg.val_pairs = val_pairs;
            cfg.workers = workers;
            if !soup.is_empty() && init.is_none() {
                anyhow::bail!("--soup averages with --init's weights: pass --init FILE-f32.onnx");
            }
            if let Some(w) = init_weight {
                if soup.is_empty() {
                    anyhow::bail!("--init-weight weighs --init in a soup: pass --soup FILE[,FILE...] too");
                }
                if !(w.is_finite() && w > 0.0) {
                    anyhow::bail!("--init-weight {w}: must be a positive number of files");
                }
                cfg.init_weight = w;
            }
            cfg.init_from = init;
            cfg.soup = soup;
            cfg.style = style;
            cfg.style_omit = style_omit;
            cfg.hand_texture = hand_texture;
            cfg.table = table;
            (cfg.posture, cfg.posture_sigma_rad) = (posture.posture, posture.posture_sigma);
            // Datasets are read, hashed and split before anything is written into `out`.
            let train_data = match &data {
                Some(spec) => {
                    use egograsp_host::train::data::{DataSpec, TrainData};
                    let specs = DataSpec::parse_list(spec)?;
                    if specs.is_empty() {
                        anyhow::bail!("--data names no dataset");
                    }
                    let val_specs = val_data.as_deref().map(DataSpec::parse_list).transpose()?.unwrap_or_default();
                    let share = val_share.unwrap_or(if val_specs.is_empty() { 0.1 } else { 0.0 });
                    eprintln!("reading and hashing {} dataset(s)", specs.len() + val_specs.len());
                    let d = TrainData::open(&specs, &val_specs, share, seed)?;
                    for r in d.records().iter().chain(&d.validation_records()) {
                        eprintln!(
                            "{}:{}: {} images in {} items, split by {} ({} of {} groups held out: {} items), sha256 {}",
                            r.kind,
                            r.path.display(),
                            r.images,
                            r.items,
                            r.split.by,
                            r.split.validation_groups,
                            r.split.groups,
                            r.split.validation_items,
                            &r.content_sha256[..16]
                        );
                    }
                    cfg.data = d.records();
                    cfg.val_data = d.validation_records();
                    cfg.synthetic_share = synthetic_share;
                    cfg.val_share = share;
                    Some(std::sync::Arc::new(d))
                }
                None => None,
            };
            let (bgs, assets) =
                backgrounds_and_assets_omitting(backgrounds.as_deref(), style_omit, hand_texture, table, posture)?;
            if style != egograsp_host::train::sample::Style::Classic && assets.photos.is_empty() {
                log::warn!(
                    "--style {} without --backgrounds: procedural backdrops only \
                     (python3 dev-tools/fetch-backgrounds.py writes data/backgrounds)",
                    style.name()
                );
            }
            let aug = train::augment_for(&cfg, bgs).with_assets(assets);
            println!(
                "training {} ({:.0} M MACs) in mode {} for {steps} steps into {}",
                cfg.net.name,
                cfg.net.macs() as f64 / 1e6,
                mode.name(),
                out.display()
            );
            let bar = indicatif::ProgressBar::new(steps as u64);
            bar.set_style(
                indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} {msg} eta {eta}")
                    .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
            );
            let summary = train::train_with(&out, &cfg, &aug, train_data, None, |step, line| {
                bar.set_position(step as u64);
                match line {
                    LogLine::Train { loss, images_per_sec, .. } => {
                        bar.set_message(format!("loss {loss:.3} {images_per_sec:.1} img/s"))
                    }
                    LogLine::Val(v) => bar.println(format!(
                        "step {}: val PCK@5px {:.3} with object, {:.3} without; 3-D {:.1} mm",
                        v.step, v.pck5_with_object, v.pck5_without_object, v.mean_mm_with_object
                    )),
                }
            })?;
            bar.finish_and_clear();
            if summary.failed_draws > 0 {
                eprintln!(
                    "{} draws failed to decode and were drawn again; {} files: {}",
                    summary.failed_draws,
                    summary.bad_files.len(),
                    summary.bad_files.iter().map(|(p, _)| p.display().to_string()).collect::<Vec<_>>().join(", ")
                );
            }
            if let Some(v) = summary.validations.last() {
                println!(
                    "step {}: val PCK@5px {:.3} with object, {:.3} without; 3-D {:.1} mm",
                    v.step, v.pck5_with_object, v.pck5_without_object, v.mean_mm_with_object
                );
            }
        }
        Command::DataBench { data, config, pairs_per_step, steps, train_steps, workers, backgrounds, json } => {
            use egograsp_host::train::{self, TrainConfig, data::DataSpec, data::TrainData, model::NetConfig};
            let net = NetConfig::named(&config)
                .ok_or_else(|| anyhow::anyhow!("--config `{config}` is not one of {}", NetConfig::NAMES.join(", ")))?;
            let workers: Vec<usize> = workers
                .split(',')
                .map(|w| w.trim().parse::<usize>().ok().filter(|&w| w > 0))
                .collect::<Option<_>>()
                .ok_or_else(|| anyhow::anyhow!("--workers `{workers}` is not a list of counts above 0, e.g. 1,2"))?;
            let specs = DataSpec::parse_list(&data)?;
            let d = std::sync::Arc::new(TrainData::open(&specs, &[], 0.0, 1)?);
            let mut cfg = TrainConfig::new(net, train::Mode::Pairs, steps, 1);
            cfg.pairs_per_step = pairs_per_step;
            cfg.data = d.records();
            let aug = train::augment_for(&cfg, backgrounds_arg(backgrounds.as_deref())?);
            let r = train::data::bench(&cfg, &aug, &d, &workers, steps, train_steps)?;
            if json {
                println!("{}", serde_json::to_string_pretty(&r)?);
            } else {
                for (w, rate) in &r.loader {
                    println!("loader, {w} worker(s): {rate:.1} samples/s");
                }
                println!(
                    "training step ({config}, {} samples, this machine's CPU): {:.1} samples/s ({:.0} ms median)",
                    r.samples_per_step,
                    r.train_samples_per_sec,
                    r.train_step_secs_median * 1e3
                );
                let best = r.loader.iter().map(|x| x.1).fold(0.0, f64::max);
                println!(
                    "{}",
                    if best >= r.train_samples_per_sec {
                        "the training step limits this run"
                    } else {
                        "the loader limits this run: add workers"
                    }
                );
            }
            if d.failed_draws() > 0 {
                eprintln!("{} draws failed to decode and were skipped", d.failed_draws());
            }
        }
        Command::Ablation { config, steps, val_every, val_pairs, target_pck, seed, out, device } => {
            use egograsp_host::train::{self, TrainConfig, model::NetConfig};
            train::set_compute(device)?;
            let net = NetConfig::named(&config)
                .ok_or_else(|| anyhow::anyhow!("--config `{config}` is not one of {}", NetConfig::NAMES.join(", ")))?;
            let mut cfg = TrainConfig::new(net, train::Mode::Pairs, steps, seed);
            cfg.val_every = val_every;
            cfg.checkpoint_every = val_every;
            cfg.val_pairs = val_pairs;
            let aug = train::augment_for(&cfg, backgrounds_arg(None)?);
            let r = train::ablation::run_ablation(&out, &cfg, &aug, target_pck, |mode, step| {
                if step % 100 == 0 {
                    eprintln!("{mode}: step {step}/{steps}");
                }
            })?;
            println!(
                "{:<14} {:>16} {:>12} {:>12} {:>12}",
                "mode", "steps to target", "final w/obj", "final w/o", "best w/obj"
            );
            for row in &r.rows {
                println!(
                    "{:<14} {:>16} {:>12.3} {:>12.3} {:>12.3}",
                    row.mode,
                    row.steps_to_target.map(|s| s.to_string()).unwrap_or("not reached".into()),
                    row.final_pck5_with_object,
                    row.final_pck5_without_object,
                    row.best_pck5_with_object
                );
            }
            println!("target: with-object PCK@5px {target_pck}; plot {}", r.plot.display());
        }
        Command::Validate { checkpoints, augment, backgrounds, pairs, seed } => {
            if pairs == 0 {
                anyhow::bail!("--pairs must be at least 1");
            }
            let aug = egograsp_host::train::sample::Augment::at(augment, backgrounds_arg(backgrounds.as_deref())?);
            for dir in &checkpoints {
                let v = egograsp_host::train::validate_checkpoint(dir, seed, pairs, &aug)?;
                println!("{}", serde_json::json!({ "checkpoint": dir, "augment": augment, "validation": v }));
            }
        }
        Command::Export { checkpoint, out, calibration_images, test_frames, float_nodes } => {
            let command = std::env::args().collect::<Vec<_>>().join(" ");
            let report = egograsp_host::train::export::export_checkpoint(
                &checkpoint,
                &out,
                calibration_images,
                test_frames,
                &float_nodes.into_iter().collect(),
                &command,
            )?;
            println!("{}", serde_json::to_string_pretty(&report)?);
        }
        Command::Eval { model, dataset, subset, json, plot, frames_out, record_card, crop_scale } => {
            let source = egograsp_host::eval::Source::parse(&dataset).map_err(anyhow::Error::msg)?;
            if let Some(name) = &record_card {
                egograsp_host::eval::check_record_name(name)?;
                if crop_scale != 1.0 {
                    anyhow::bail!("--record-card records the training framing: leave --crop-scale at 1");
                }
            }
            let (r, records) = egograsp_host::eval::evaluate_frames_framed(&model, &source, subset, crop_scale)?;
            if let Some(name) = &record_card {
                let card =
                    egograsp_host::eval::record_in_card(&model, &egograsp_host::eval::keypoint_metrics(name, &r))?;
                eprintln!("recorded under `{name}` in {}", card.display());
            }
            if let Some(p) = &frames_out {
                let mut text = String::new();
                for rec in &records {
                    text.push_str(&serde_json::to_string(rec)?);
                    text.push('\n');
                }
                std::fs::write(p, text).with_context(|| format!("{}: cannot write the frame records", p.display()))?;
            }
            if let Some(p) = &plot {
                egograsp_host::eval::plot_pck(&r, p)?;
            }
            if json {
                println!("{}", serde_json::to_string_pretty(&r)?);
            } else {
                println!(
                    "{} frames ({} skipped): 2-D AUC 0-30 px {:.3}, mean {:.2} px; 3-D mean {} mm",
                    r.frames,
                    r.skipped_frames,
                    r.auc_2d,
                    r.mean_2d_px,
                    r.mean_3d_mm.map(|v| format!("{v:.1}")).unwrap_or("-".into())
                );
            }
        }
        Command::Grasp {
            command:
                GraspCommand::Train {
                    taxonomy,
                    out,
                    samples,
                    steps,
                    noise_mm,
                    theta_jitter,
                    builds,
                    seed,
                    from_model,
                    model_share,
                    hidden,
                    frames,
                },
        } => {
            use egograsp::taxonomy::Taxonomy;
            use egograsp_host::train::grasp;
            let taxonomy = match taxonomy {
                TaxonomyArg::Feix33 => Taxonomy::Feix33,
                TaxonomyArg::Cutkosky17 => Taxonomy::Cutkosky17,
            };
            let cfg = grasp::GraspTrainConfig {
                taxonomy,
                samples,
                steps,
                batch: 256,
                hidden,
                learning_rate: 2e-3,
                noise_mm,
                theta_sigma_rad: theta_jitter,
                builds,
                model_share,
                seed,
            };
            if !(0.0..=1.0).contains(&theta_jitter) {
                anyhow::bail!("--theta-jitter must be between 0 and 1 rad, not {theta_jitter}");
            }
            if !(0.0..=1.0).contains(&model_share) {
                anyhow::bail!("--model-share must be between 0 and 1, not {model_share}");
            }
            if hidden == 0 {
                anyhow::bail!("--hidden must be at least 1");
            }
            // Every model is loaded once before the long estimation starts, so that a bad path
            // is named at once and not after the first model's minutes of work.
            for kp in &from_model {
                egograsp::model::LoadedModel::load(kp).with_context(|| format!("--from-model {}", kp.display()))?;
            }
            const POSE_SEED: u64 = 77;
            let n_train = frames * 4 / 5;
            let mut train_poses = Vec::new();
            let mut held_out = Vec::new();
            for (i, kp) in from_model.iter().enumerate() {
                eprintln!("estimating poses with {} on {frames} rendered frames", kp.display());
                train_poses.extend(egograsp_host::eval::predicted_poses(kp, POSE_SEED, 0, n_train, 256)?);
                if i == 0 {
                    held_out = egograsp_host::eval::predicted_poses(kp, POSE_SEED, n_train, frames - n_train, 256)?;
                }
            }
            let (net, rep) = grasp::train_classifier(&cfg, &train_poses);
            let held_out_rep = (!held_out.is_empty()).then(|| grasp::evaluate_mlp(&net, &held_out, taxonomy));
            let name = out.file_name().map(|s| s.to_string_lossy().to_string()).unwrap_or("grasp".into());
            let model_data = if from_model.is_empty() {
                String::new()
            } else {
                let names: Vec<String> = from_model.iter().map(|p| p.display().to_string()).collect();
                format!(
                    "; {:.0} % of every batch: the poses {} {} on {} rendered frames (synth seed {POSE_SEED}, frames 0..{n_train}; {} poses)",
                    model_share * 100.0,
                    names.join(" and "),
                    if names.len() == 1 { "estimates" } else { "estimate" },
                    n_train,
                    train_poses.len(),
                )
            };
            let provenance = egograsp::contract::Provenance {
                command: std::env::args().collect::<Vec<_>>().join(" "),
                data: format!(
                    "{samples} synthetic grasp poses (egograsp-host synth rig, 33 Feix types in turn), seed {seed}, joint-angle jitter {theta_jitter} rad{}, joint noise {noise_mm} mm{model_data}",
                    if builds { ", a build per hand" } else { "" }
                ),
                seed,
                commit: egograsp::build_info::GIT_DESCRIBE.into(),
                created: None,
            };
            let (bytes, mut card) = grasp::export_classifier(&net, taxonomy, &name, provenance);
            card.metrics.insert("synthetic_test_poses.accuracy".into(), f64::from(rep.accuracy));
            card.metrics.insert("synthetic_test_poses.samples".into(), rep.samples as f64);
            if let Some(h) = &held_out_rep {
                card.metrics.insert("model_poses_held_out.accuracy".into(), f64::from(h.accuracy));
                card.metrics.insert("model_poses_held_out.samples".into(), h.samples as f64);
                println!("accuracy {:.3} on {} held-out poses estimated by the keypoint model", h.accuracy, h.samples);
            }
            let dir = out.parent().map(|p| p.to_path_buf()).unwrap_or_default();
            let onnx = dir.join(format!("{name}.onnx"));
            std::fs::write(&onnx, bytes)?;
            std::fs::write(egograsp::model::card_path(&onnx), card.to_json())?;
            grasp::confusion_png(&rep, &dir.join(format!("{name}-confusion.png")))?;
            println!("{}: accuracy {:.3} on {} held-out synthetic poses", onnx.display(), rep.accuracy, rep.samples);
        }
        Command::Grasp {
            command:
                GraspCommand::Eval { model, classifier, dataset, json, confusion, detector, min_score, poses, record_card },
        } => {
            let source = egograsp_host::eval::Source::parse(&dataset).map_err(anyhow::Error::msg)?;
            if let Some(name) = &record_card {
                egograsp_host::eval::check_record_name(name)?;
            }
            let r = egograsp_host::eval::grasp_evaluate(
                model.as_deref(),
                &classifier,
                &source,
                detector.as_deref().map(|d| (d, min_score)),
                poses,
            )?;
            if let Some(p) = &confusion {
                egograsp_host::train::grasp::confusion_png(&r.report, p)?;
            }
            if let Some(name) = &record_card {
                let card =
                    egograsp_host::eval::record_in_card(&classifier, &egograsp_host::eval::grasp_metrics(name, &r))?;
                eprintln!("recorded under `{name}` in {}", card.display());
            }
            if json {
                println!("{}", serde_json::to_string_pretty(&r)?);
            } else {
                println!(
                    "{} frames ({} skipped, {} outside Feix's 33): 33-class accuracy {}, 17-class accuracy {:.3}",
                    r.frames,
                    r.skipped_frames,
                    r.outside_feix_frames,
                    r.accuracy_33.map(|a| format!("{a:.3}")).unwrap_or("-".into()),
                    r.accuracy_17
                );
            }
        }
        Command::AugmentPreview {
            seed,
            backgrounds,
            style,
            style_omit,
            hand_texture,
            table,
            posture,
            augment,
            randconv,
            erase,
            image_edge,
            out,
        } => {
            use egograsp_host::train::sample::{Augment, augment_preview};
            let randconv = augmentation_share("--randconv", randconv, augment)?;
            let erase = augmentation_share("--erase", erase, augment)?;
            let image_edge = augmentation_share("--image-edge", image_edge, augment)?;
            let (bgs, assets) =
                backgrounds_and_assets_omitting(backgrounds.as_deref(), style_omit, hand_texture, table, posture)?;
            let aug = Augment::at(augment, bgs)
                .with_assets(assets)
                .with_randconv(randconv)
                .with_erase(erase)
                .with_image_edge(image_edge);
            augment_preview(&out, seed, &aug, style)?;
            println!("wrote {}", out.display());
        }
        Command::SynthBench { runs } => {
            let crop = egograsp_host::synth::bench::median_render_secs(128, 128, true, runs);
            let full = egograsp_host::synth::bench::median_render_secs(1280, 720, false, runs.min(11));
            println!("128x128 hand crop (pair view): {:.3} ms median, {:.0} frames/s", crop * 1e3, 1.0 / crop);
            println!("1280x720 egocentric view:     {:.1} ms median", full * 1e3);
            let rig = egograsp_host::synth::bench::median_rig_view_secs(1280, 720, runs.min(11));
            println!("1280x720 rig view (cube, hand, object, supersampled edges): {:.1} ms median", rig * 1e3);
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::error_chain;

    #[test]
    fn an_error_chain_names_each_cause_once() {
        let io = || std::io::Error::new(std::io::ErrorKind::NotFound, "No such file or directory (os error 2)");
        // A library error that says its source, as the host's do.
        let lib = egograsp_host::detect::DetectError::Io { path: "runs/x/m-f32.onnx".into(), source: io() };
        let e = anyhow::Error::new(lib);
        assert_eq!(error_chain(&e), "runs/x/m-f32.onnx: No such file or directory (os error 2)");
        // A context above it keeps both.
        let e = e.context("reading the soup");
        assert_eq!(error_chain(&e), "reading the soup: runs/x/m-f32.onnx: No such file or directory (os error 2)");
        assert_eq!(error_chain(&anyhow::Error::new(io())), "No such file or directory (os error 2)");
        // A cause whose words only appear inside another's is still said.
        let e = anyhow::anyhow!("missing").context("missing file");
        assert_eq!(error_chain(&e), "missing file: missing");
    }
}
