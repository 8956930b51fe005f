//! The annotation commands: `annotate bench` (the multi-view fitter on synthetic sessions).

use anyhow::Result;
use clap::Subcommand;
use egograsp_host::annotate::bench::{FitBenchOptions, fit_benchmark};
use egograsp_host::annotate::fit::Kernel;

#[derive(Subcommand)]
pub enum AnnotateCommand {
    /// The hand-model fitter on rendered rig frames (three calibrated views, simulated
    /// keypoints with σ noise and outliers): 3-D joint error against the truth, joint limits,
    /// time per frame on one thread.
    Bench {
        #[arg(long, default_value_t = 200)]
        frames: usize,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        #[arg(long, default_value_t = 2.0)]
        noise_px: f64,
        #[arg(long, default_value_t = 0.15)]
        outliers: f64,
        /// Fit the with-object views instead of the no-object ones.
        #[arg(long)]
        with_object: bool,
        #[arg(long, value_enum, default_value = "huber")]
        kernel: Kernel,
        /// Start each frame from the previous frame's fit.
        #[arg(long)]
        warm_start: bool,
        #[arg(long)]
        json: bool,
    },
    /// Pair QA on rendered pairs: the stillness score of still pairs and of pairs whose hand
    /// moved between the two sets, and how many the threshold accepts.
    BenchPairs {
        #[arg(long, default_value_t = 200)]
        pairs: usize,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        #[arg(long, default_value_t = 256)]
        size: u32,
        #[arg(long, default_value_t = 5.0)]
        moved_mm: f64,
    },
    /// γ (a person's bone scales) from a rendered spread-hand capture of a hand with known
    /// scales, against the truth.
    BenchGamma {
        #[arg(long, default_value_t = 10)]
        frames: usize,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// The true scales, thumb first.
        #[arg(long, value_delimiter = ',', default_value = "1.06,0.93,1.04,0.97,1.09")]
        gamma: Vec<f64>,
    },
}

pub fn annotate(command: AnnotateCommand) -> Result<()> {
    match command {
        AnnotateCommand::BenchPairs { pairs, seed, size, moved_mm } => {
            use egograsp_host::annotate::pairs::{MAX_CHANGED_SHARE, pair_benchmark};
            let (still, moved) = pair_benchmark(pairs, seed, size, moved_mm);
            let summary = |name: &str, v: &[egograsp_host::annotate::pairs::PairScore]| {
                let mut s: Vec<f64> = v.iter().map(|p| p.changed_share).collect();
                s.sort_by(f64::total_cmp);
                let q = |p: f64| s.get(((s.len().max(1) - 1) as f64 * p).round() as usize).copied().unwrap_or(f64::NAN);
                println!(
                    "{name:<28} {:>4} pairs: accepted {:>4}, rejected {:>4}; changed share min {:.4} median {:.4} max {:.4}",
                    v.len(),
                    v.iter().filter(|p| p.accepted).count(),
                    v.iter().filter(|p| !p.accepted).count(),
                    q(0.0),
                    q(0.5),
                    q(1.0)
                );
            };
            println!("pairs at {size}x{size}, threshold {MAX_CHANGED_SHARE}");
            summary("still", &still);
            summary(&format!("hand moved {moved_mm} mm"), &moved);
        }
        AnnotateCommand::BenchGamma { frames, seed, gamma } => {
            let truth: [f64; 5] = gamma
                .as_slice()
                .try_into()
                .map_err(|_| anyhow::anyhow!("--gamma: five scales, thumb first (got {})", gamma.len()))?;
            let views = egograsp_host::annotate::bench::spread_hand_frames(truth, frames, seed, 1280, 720);
            let t0 = std::time::Instant::now();
            let (got, poses, median) = egograsp_host::annotate::gamma::fit_gamma(
                &egograsp_host::hand::HandGeometry::default(),
                &views,
                [1.0; 5],
                &egograsp_host::annotate::fit::FitOptions::default(),
                4,
            )?;
            let secs = t0.elapsed().as_secs_f64();
            let errors: Vec<String> =
                got.iter().zip(truth).map(|(g, t)| format!("{:+.2} %", 100.0 * (g / t - 1.0))).collect();
            println!("{frames} spread-hand frames (3 views, σ 2 px, 15 % outliers), {} fitted", poses.len());
            println!(
                "γ {got:.4?} against {truth:?}: {}; median reprojection {median:.2} px; {secs:.2} s",
                errors.join(", ")
            );
        }
        AnnotateCommand::Bench { frames, seed, noise_px, outliers, with_object, kernel, warm_start, json } => {
            if !(0.0..=1.0).contains(&outliers) {
                anyhow::bail!("--outliers {outliers}: a share between 0 and 1");
            }
            let opts = FitBenchOptions {
                frames,
                seed,
                noise_px,
                outlier_share: outliers,
                with_object,
                kernel,
                warm_start,
                ..FitBenchOptions::default()
            };
            let r = fit_benchmark(&opts);
            if json {
                println!("{}", serde_json::to_string_pretty(&r)?);
            } else {
                println!(
                    "{} rig frames (3 views, {}), keypoints σ {noise_px} px with {:.0} % outliers, kernel {}: {} fitted, {} failed",
                    r.frames,
                    r.views,
                    100.0 * outliers,
                    r.kernel,
                    r.fitted,
                    r.failed
                );
                println!(
                    "3-D joint error: median {:.2} mm, p95 {:.2} mm, mean {:.2} mm; reprojection median {:.2} px",
                    r.joint_error_median_mm, r.joint_error_p95_mm, r.joint_error_mean_mm, r.reprojection_median_px
                );
                println!(
                    "worst joint-limit excess {:.3}°; fit time p50 {:.2} ms per frame (one thread)",
                    r.worst_limit_excess_deg, r.fit_ms_p50
                );
            }
        }
    }
    Ok(())
}
