//! The paper's ablation of how pairs are fed: the three modes trained at one equal budget
//! (same images per step, same steps, same seed), validation PCK against steps in one plot,
//! and the steps each mode needs to reach a target PCK.

use std::path::{Path, PathBuf};

use serde::Serialize;

use super::plot::{PALETTE, Series, line_plot};
use super::sample::Augment;
use super::{Mode, TrainConfig, TrainError, Validation, train};

/// One mode's outcome.
#[derive(Debug, Clone, Serialize)]
pub struct AblationRow {
    pub mode: &'static str,
    /// First validated step whose with-object PCK@5px reaches the target.
    pub steps_to_target: Option<usize>,
    pub final_pck5_with_object: f32,
    pub final_pck5_without_object: f32,
    pub best_pck5_with_object: f32,
    pub validations: Vec<Validation>,
}

#[derive(Debug, Clone, Serialize)]
pub struct AblationReport {
    pub config: String,
    pub steps: usize,
    pub images_per_step: usize,
    pub seed: u64,
    pub target_pck5_with_object: f32,
    pub rows: Vec<AblationRow>,
    pub plot: PathBuf,
}

/// The first validation at or above `target`.
pub fn steps_to_target(vals: &[Validation], target: f32) -> Option<usize> {
    vals.iter().find(|v| v.pck5_with_object >= target).map(|v| v.step)
}

/// Trains each mode into `out/<mode>` (resuming any that were interrupted) and writes
/// `out/ablation.png` and `out/ablation.json`.
pub fn run_ablation(
    out: &Path,
    base: &TrainConfig,
    aug: &Augment,
    target: f32,
    mut progress: impl FnMut(&'static str, usize),
) -> Result<AblationReport, TrainError> {
    let mut rows = Vec::new();
    for mode in [Mode::Pairs, Mode::RandomPairs, Mode::Single] {
        let cfg = TrainConfig { mode, ..base.clone() };
        let summary = train(&out.join(mode.name()), &cfg, aug, None, |step, _| progress(mode.name(), step))?;
        let vals = summary.validations;
        let last = vals.last().copied();
        rows.push(AblationRow {
            mode: mode.name(),
            steps_to_target: steps_to_target(&vals, target),
            final_pck5_with_object: last.map(|v| v.pck5_with_object).unwrap_or(0.0),
            final_pck5_without_object: last.map(|v| v.pck5_without_object).unwrap_or(0.0),
            best_pck5_with_object: vals.iter().map(|v| v.pck5_with_object).fold(0.0, f32::max),
            validations: vals,
        });
    }
    let series: Vec<Series> = rows
        .iter()
        .zip(PALETTE)
        .map(|(r, colour)| Series {
            name: format!("{} (PCK@5px, with object)", r.mode),
            points: r.validations.iter().map(|v| (v.step as f32, v.pck5_with_object)).collect(),
            colour,
        })
        .collect();
    let plot = out.join("ablation.png");
    line_plot(&plot, &series, Some((0.0, 1.0)))
        .map_err(|e| TrainError::Checkpoint { path: plot.clone(), message: e.to_string() })?;
    let report = AblationReport {
        config: base.net.name.clone(),
        steps: base.steps,
        images_per_step: 2 * base.pairs_per_step,
        seed: base.seed,
        target_pck5_with_object: target,
        rows,
        plot,
    };
    let json = out.join("ablation.json");
    std::fs::write(&json, serde_json::to_string_pretty(&report).unwrap_or_default())
        .map_err(|source| TrainError::Io { path: json.clone(), source })?;
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn steps_to_target_is_the_first_validation_reaching_it() {
        let v = |step, p| Validation {
            step,
            pck5_with_object: p,
            pck5_without_object: p,
            auc_with_object: 0.0,
            auc_without_object: 0.0,
            mean_mm_with_object: 0.0,
        };
        let vals = [v(0, 0.0), v(50, 0.2), v(100, 0.31), v(150, 0.29), v(200, 0.4)];
        assert_eq!(steps_to_target(&vals, 0.3), Some(100));
        assert_eq!(steps_to_target(&vals, 0.5), None);
    }
}
