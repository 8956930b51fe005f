//! ONNX models loaded with tract once, checked against their cards, run frame after frame.
//!
//! The device and the host's evaluation both run models through this module, so an exported
//! model is measured with exactly the code that ships.

use std::path::{Path, PathBuf};

use tract_onnx::prelude::*;

use crate::contract::{CardError, ModelCard, OutputRole};

/// A model that cannot be loaded or run.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    #[error("model {}: not found. {hint}", path.display())]
    Missing { path: PathBuf, hint: &'static str },
    #[error("model card {}: {source}", path.display())]
    Card { path: PathBuf, source: CardError },
    #[error("{}: {source}", path.display())]
    Io { path: PathBuf, source: std::io::Error },
    #[error("model {}: tract cannot load it: {message}", path.display())]
    Load { path: PathBuf, message: String },
    #[error("model {}: {what} does not match its card: the card says {card}, the model has {model}", path.display())]
    Mismatch { path: PathBuf, what: String, card: String, model: String },
    #[error("model {name}: inference failed: {message}")]
    Run { name: String, message: String },
}

/// Why int8 graphs are slow on this CPU, where they are: an x86-64 CPU without VNNI runs
/// tract 0.23's integer products in its AVX2 kernel, whose inner loop loads with a non-VEX
/// `movq` (a transition penalty on every step: 30-50x slower than the f32 graph on Zen 3; 5x
/// on a Zen 1, not profiled; docs/speed.md), and even with that fixed it is 3-4x
/// slower than f32 there. `None` on aarch64,
/// where tract's NEON int8 kernels are the fast path, and on VNNI parts.
pub fn int8_slow_here() -> Option<&'static str> {
    #[cfg(target_arch = "x86_64")]
    {
        if !std::arch::is_x86_feature_detected!("avx512vnni") && !std::arch::is_x86_feature_detected!("avxvnni") {
            return Some(
                "this x86-64 CPU has no VNNI: tract's int8 kernels run 5-50x slower than f32 here; \
                 --precision f32 is the fast form (docs/speed.md)",
            );
        }
    }
    None
}

/// tract's knob for the smallest kernel (taps) whose f32 convolution gathers its patches
/// inside the matrix product (`LazyIm2col`) instead of copying them out first (`Im2col`).
pub const LAZY_IM2COL_KNOB: &str = "TRACT_LAZY_IM2COL_MIN_KERNEL";

/// The value the device gives that knob: 4, where tract's default is 6. Our upsampling is
/// four 2x2 phase convolutions per stage (4 taps), which tract's default leaves to the
/// eager copy, one copy per phase of the same input. Gathered lazily, the f32 pipeline's
/// p50 fell by about 7 % on a Zen 3 core (docs/speed.md, session 21); the products are the
/// same, so the outputs are too (`tests/integration/models.rs`). int8 graphs are not
/// affected: tract copies every quantised convolution's patches eagerly, and the device puts
/// its own copy in place of each (`inference::im2col`).
pub const LAZY_IM2COL_MIN_TAPS: &str = "4";

/// `into_optimized` with the device's tract knobs. A knob set in the environment is left
/// to tract, so `TRACT_LAZY_IM2COL_MIN_KERNEL=6` measures tract's default side by side.
fn optimise(graph: InferenceModel) -> TractResult<TypedModel> {
    if std::env::var_os(LAZY_IM2COL_KNOB).is_some() {
        return graph.into_optimized();
    }
    let scope = tract_onnx::tract_core::knobs::KnobScope::new([(LAZY_IM2COL_KNOB, LAZY_IM2COL_MIN_TAPS)])?;
    scope.enter(|| graph.into_optimized())
}

/// Whose code runs the int8 graphs' patch copies and quantisations (docs/speed.md, "Session
/// 43").
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GraphOps {
    /// The device's: [`crate::inference::im2col::TableIm2col`] in place of tract's `Im2col` and
    /// [`crate::inference::quantize::QuantizeU8`] in place of its `QuantizeLinearU8`. The same
    /// bytes, faster.
    Device,
    /// tract's own, to measure against and to check that the values are the same.
    Tract,
}

/// The environment variable that keeps tract's ops (`EGOGRASP_OPS=tract`), so that the two
/// can be timed with any command.
pub const GRAPH_OPS_VAR: &str = "EGOGRASP_OPS";

impl GraphOps {
    /// [`GraphOps::Device`] unless `EGOGRASP_OPS=tract`.
    pub fn from_env() -> Self {
        match std::env::var(GRAPH_OPS_VAR) {
            Ok(v) if v.eq_ignore_ascii_case("tract") => GraphOps::Tract,
            _ => GraphOps::Device,
        }
    }
}

/// The card beside a model: `models/edge-int8.onnx` → `models/edge-int8.json`.
pub fn card_path(model: &Path) -> PathBuf {
    model.with_extension("json")
}

/// Reads and validates the card of `model`, checking that the card names this file.
pub fn load_card(model: &Path) -> Result<ModelCard, ModelError> {
    if !model.is_file() {
        return Err(ModelError::Missing {
            path: model.to_path_buf(),
            hint: "Train and export one with `egograsp-host export` (docs/models.md).",
        });
    }
    let path = card_path(model);
    let text = std::fs::read_to_string(&path).map_err(|source| ModelError::Io { path: path.clone(), source })?;
    let card = ModelCard::from_json(&text).map_err(|source| ModelError::Card { path: path.clone(), source })?;
    let file_name = model.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    if card.file != file_name {
        return Err(ModelError::Card {
            path,
            source: CardError::Field {
                field: "file",
                reason: format!("names `{}` but sits beside `{file_name}`", card.file),
            },
        });
    }
    Ok(card)
}

type Plan = TypedSimplePlan;

/// One node's share of a run in [`LoadedModel::profile`].
#[derive(Debug, Clone, PartialEq)]
pub struct NodeTime {
    /// The node's name in the optimised graph (the ONNX node's name plus tract's suffixes).
    pub node: String,
    /// The tract operator that runs it (`Conv`, `OptMatMul`, `Add`, ...).
    pub op: String,
    pub median_ms: f64,
}

/// A model optimised for its card's input shape, with the output order resolved by role.
pub struct LoadedModel {
    pub card: ModelCard,
    pub path: PathBuf,
    state: TypedSimpleState,
    /// Position of each card output in tract's output list.
    output_slots: Vec<usize>,
}

impl std::fmt::Debug for LoadedModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LoadedModel").field("path", &self.path).field("card", &self.card.name).finish()
    }
}

impl LoadedModel {
    /// Loads `model` and its card, fixes the input shape to the card's, optimises once and
    /// checks every output's shape against the card.
    pub fn load(model: &Path) -> Result<Self, ModelError> {
        let card = load_card(model)?;
        Self::load_with_card(model, card)
    }

    pub fn load_with_card(model: &Path, card: ModelCard) -> Result<Self, ModelError> {
        Self::load_with(model, card, GraphOps::from_env())
    }

    /// [`LoadedModel::load_with_card`] with the int8 graphs' ops chosen by the caller.
    pub fn load_with(model: &Path, card: ModelCard, ops: GraphOps) -> Result<Self, ModelError> {
        let path = model.to_path_buf();
        let load = |e: TractError| ModelError::Load { path: path.clone(), message: format!("{e:#}") };
        let mut graph = tract_onnx::onnx().model_for_path(model).map_err(load)?;
        graph.set_input_fact(0, f32::fact(&card.input.shape).into()).map_err(load)?;
        let mut typed = optimise(graph).map_err(load)?;
        if ops == GraphOps::Device {
            let copies = crate::inference::im2col::install(&mut typed).map_err(load)?;
            let quantisations = crate::inference::quantize::install(&mut typed).map_err(load)?;
            // On a CPU whose kernels take another panel layout the counts say it: 0 copies.
            log::debug!(
                "model {}: the device's ops in place of {copies} of tract's Im2col and {quantisations} QuantizeLinearU8",
                path.display()
            );
        }

        let inputs = typed.input_outlets().map_err(load)?;
        if inputs.len() != 1 {
            return Err(mismatch(&path, "the number of inputs", "1", inputs.len()));
        }
        let in_name = &typed.node(inputs[0].node).name;
        if *in_name != card.input.name {
            return Err(mismatch(&path, "the input name", &card.input.name, in_name));
        }
        let outlets = typed.output_outlets().map_err(load)?.to_vec();
        let names: Vec<String> = outlets
            .iter()
            .map(|o| typed.outlet_label(*o).map(str::to_string).unwrap_or_else(|| typed.node(o.node).name.clone()))
            .collect();
        let mut output_slots = Vec::with_capacity(card.outputs.len());
        for spec in &card.outputs {
            let Some(slot) = names.iter().position(|n| *n == spec.name) else {
                return Err(mismatch(&path, "the outputs", &spec.name, format!("{names:?}")));
            };
            let fact = typed.outlet_fact(outlets[slot]).map_err(load)?;
            let shape: Option<Vec<usize>> = fact.shape.as_concrete().map(|s| s.to_vec());
            if shape.as_deref() != Some(spec.shape.as_slice()) {
                return Err(mismatch(
                    &path,
                    &format!("output `{}` shape", spec.name),
                    format!("{:?}", spec.shape),
                    format!("{:?}", fact.shape),
                ));
            }
            output_slots.push(slot);
        }
        let plan = Plan::new(typed).map_err(load)?;
        let state = plan.spawn().map_err(load)?;
        Ok(LoadedModel { card, path, state, output_slots })
    }

    /// Runs the model on `input` (the card's input shape) and returns the outputs in card order.
    pub fn run(&mut self, input: Tensor) -> Result<TVec<TValue>, ModelError> {
        let run = |e: TractError| ModelError::Run { name: self.card.name.clone(), message: format!("{e:#}") };
        let mut out = self.state.run(tvec!(input.into_tvalue())).map_err(run)?;
        let mut ordered = TVec::with_capacity(self.output_slots.len());
        for &slot in &self.output_slots {
            // Each slot appears once; taking leaves a cheap placeholder behind.
            ordered.push(std::mem::replace(&mut out[slot], Tensor::default().into_tvalue()));
        }
        Ok(ordered)
    }

    /// Times every node of the optimised graph over `runs` runs of `input` (after one warm-up
    /// run), through tract's own evaluation hook: the per-op profile of `egograsp bench
    /// --profile`. Each node's figure is its median over the runs, so the rows add up to about
    /// one run's time and a slow outlier run does not skew one op.
    pub fn profile(&mut self, input: &Tensor, runs: usize) -> Result<Vec<NodeTime>, ModelError> {
        let name = self.card.name.clone();
        let fail = |e: TractError| ModelError::Run { name: name.clone(), message: format!("{e:#}") };
        self.state.run(tvec!(input.clone().into_tvalue())).map_err(fail)?;
        let nodes = self.state.model().nodes().len();
        let mut times: Vec<Vec<f64>> = vec![Vec::with_capacity(runs); nodes];
        for _ in 0..runs.max(1) {
            self.state
                .run_plan_with_eval(tvec!(input.clone().into_tvalue()), |ctx, state, node, inputs| {
                    let start = std::time::Instant::now();
                    let out = tract_onnx::tract_core::plan::eval(ctx, state, node, inputs);
                    if let Some(t) = times.get_mut(node.id) {
                        t.push(start.elapsed().as_secs_f64() * 1e3);
                    }
                    out
                })
                .map_err(fail)?;
        }
        let model = self.state.model();
        let mut rows: Vec<NodeTime> = model
            .nodes()
            .iter()
            .zip(times.iter_mut())
            .filter(|(_, t)| !t.is_empty())
            .map(|(node, t)| {
                t.sort_by(f64::total_cmp);
                NodeTime { node: node.name.clone(), op: node.op().name().to_string(), median_ms: t[t.len() / 2] }
            })
            .collect();
        rows.sort_by(|a, b| b.median_ms.total_cmp(&a.median_ms));
        Ok(rows)
    }

    /// A zeroed tensor of the card's input shape: the buffer a runner fills frame after frame.
    pub fn input_buffer(&self) -> Result<Tensor, ModelError> {
        Tensor::zero::<f32>(&self.card.input.shape)
            .map_err(|e| ModelError::Run { name: self.card.name.clone(), message: format!("{e:#}") })
    }

    /// The error of a model that is not what its runner needs: `what` should be `want`.
    pub fn unfit(&self, what: &str, want: &str) -> ModelError {
        mismatch(&self.path, what, want, "absent or different")
    }

    /// Index in [`LoadedModel::run`]'s outputs of the output with `role`.
    pub fn output_index(&self, role: OutputRole) -> Option<usize> {
        self.card.outputs.iter().position(|o| o.role == role)
    }
}

fn mismatch(path: &Path, what: &str, card: impl ToString, model: impl std::fmt::Debug) -> ModelError {
    let model = format!("{model:?}");
    ModelError::Mismatch {
        path: path.to_path_buf(),
        what: what.to_string(),
        card: card.to_string(),
        model: model.trim_matches('"').to_string(),
    }
}
