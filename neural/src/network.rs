//! The networks: fully connected layers (PyTorch `nn.Linear` layout), the two architectures,
//! normalisation, inference with the exact input Jacobian, and per-sample back-propagation
//! for training.

use std::fmt;
use std::str::FromStr;

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::activation::Activation;
use crate::error::NeuralError;
use crate::infer;

/// Outputs of every model: body accelerations (u_dot, v_dot, w_dot in m/s^2, r_dot in rad/s^2).
pub const OUTPUTS: usize = 4;
/// Largest input count a network may have.
pub const MAX_INPUTS: usize = 16;
/// Largest hidden-layer width.
pub const MAX_WIDTH: usize = 512;

/// Names of the four outputs, for reports.
pub const DOF_NAMES: [&str; OUTPUTS] = ["u_dot", "v_dot", "w_dot", "r_dot"];

/// The arithmetic of inference ([`Network::predict`], [`Network::predict_with_jacobian`] and
/// the EKF's calls through `NeuralModel`). Training, and the parameters in memory and on
/// disk, are always f64.
///
/// - `F64` (the default of a [`Network`]): within 1e-12 relative of the straightforward
///   passes, bit for bit where no `exp` is involved at the baseline SIMD level.
/// - `F32`: the weights rounded to f32 once, and every sum in f32: twice the SIMD width and
///   half the weight bytes (42 KB instead of 84 KB for the per-DOF default model's two
///   weight copies, against a 32 KB L1 cache). The outputs are within 1.7e-7 of the f64
///   ones in normalised units (test, bound 2e-6), far below a trained network's own
///   error. The default of the EKF's `NeuralConfig`.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, Default, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "lowercase")]
pub enum Precision {
    /// Double precision.
    #[default]
    F64,
    /// Single precision.
    F32,
}

impl std::str::FromStr for Precision {
    type Err = NeuralError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "f64" => Ok(Self::F64),
            "f32" => Ok(Self::F32),
            _ => Err(NeuralError::UnknownPrecision(s.to_owned())),
        }
    }
}

impl std::fmt::Display for Precision {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::F64 => "f64",
            Self::F32 => "f32",
        })
    }
}

/// How the four accelerations are predicted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum Architecture {
    /// Four networks with one output each (the thesis' "1-D models"; its better one).
    #[default]
    PerDof,
    /// One network with four outputs (the thesis' "4-D model").
    Joint,
}

impl Architecture {
    /// Both, per-DOF first.
    pub const ALL: [Architecture; 2] = [Self::PerDof, Self::Joint];

    /// The command-line and file name (`per-dof`, `joint`).
    pub fn name(self) -> &'static str {
        match self {
            Self::PerDof => "per-dof",
            Self::Joint => "joint",
        }
    }

    /// (number of networks, outputs of each).
    pub fn layout(self) -> (usize, usize) {
        match self {
            Self::PerDof => (OUTPUTS, 1),
            Self::Joint => (1, OUTPUTS),
        }
    }
}

impl fmt::Display for Architecture {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Architecture {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.to_ascii_lowercase().as_str() {
            "per-dof" | "perdof" | "1d" => Ok(Self::PerDof),
            "joint" | "4d" => Ok(Self::Joint),
            _ => Err(format!(
                "unknown architecture {s:?} (expected per-dof or joint)"
            )),
        }
    }
}

/// What the network is fed besides the body velocities (u, v, w, r).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum InputKind {
    /// Generalized thrust X, Y, Z (N) and N (N m) from the rotor commands through the
    /// thruster model and allocation: 8 inputs. The only kind the EKF model accepts (its
    /// `Inputs` carry the generalized thrust).
    #[default]
    Thrust,
    /// The raw rotor commands of every thruster: 4 + thruster count inputs. The network then
    /// has to learn the thruster model and geometry as well.
    Rotor,
}

impl InputKind {
    /// The command-line and file name (`thrust`, `rotor`).
    pub fn name(self) -> &'static str {
        match self {
            Self::Thrust => "thrust",
            Self::Rotor => "rotor",
        }
    }
}

impl fmt::Display for InputKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for InputKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.to_ascii_lowercase().as_str() {
            "thrust" | "tau" => Ok(Self::Thrust),
            "rotor" | "rotor-commands" => Ok(Self::Rotor),
            _ => Err(format!(
                "unknown input kind {s:?} (expected thrust or rotor)"
            )),
        }
    }
}

/// Shape of a model: architecture, activation, inputs and hidden-layer widths.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct NetworkSpec {
    /// Per-DOF or joint.
    pub architecture: Architecture,
    /// Hidden-layer non-linearity.
    pub activation: Activation,
    /// What the inputs after (u, v, w, r) are.
    pub input_kind: InputKind,
    /// Number of inputs (velocities first).
    pub inputs: usize,
    /// Width of each hidden layer (of each network, for per-DOF).
    pub hidden: Vec<usize>,
}

impl Default for NetworkSpec {
    /// Per-DOF, SELU, thrust inputs, two hidden layers of 32.
    fn default() -> Self {
        Self {
            architecture: Architecture::PerDof,
            activation: Activation::Selu,
            input_kind: InputKind::Thrust,
            inputs: 8,
            hidden: vec![32, 32],
        }
    }
}

impl NetworkSpec {
    /// Checks the sizes against the inference limits.
    pub fn validate(&self) -> Result<(), NeuralError> {
        if self.inputs <= 4 || self.inputs > MAX_INPUTS {
            return Err(NeuralError::InvalidSpec(format!(
                "{} inputs: need 5..={MAX_INPUTS} (u, v, w, r and the thrust inputs)",
                self.inputs
            )));
        }
        if self.input_kind == InputKind::Thrust && self.inputs != 8 {
            return Err(NeuralError::InvalidSpec(format!(
                "thrust inputs are u, v, w, r, X, Y, Z, N (8), got {}",
                self.inputs
            )));
        }
        if self.hidden.is_empty() || self.hidden.iter().any(|&w| w == 0 || w > MAX_WIDTH) {
            return Err(NeuralError::InvalidSpec(format!(
                "hidden layers {:?}: need at least one, each 1..={MAX_WIDTH} wide",
                self.hidden
            )));
        }
        Ok(())
    }

    /// Layer sizes of each network: inputs, hidden..., outputs.
    pub fn layer_sizes(&self) -> Vec<usize> {
        let (_, outs) = self.architecture.layout();
        std::iter::once(self.inputs)
            .chain(self.hidden.iter().copied())
            .chain(std::iter::once(outs))
            .collect()
    }
}

/// Affine normalisation of inputs and outputs, stored with the weights: the network sees
/// `(x - input_mean) / input_std` and its raw output `y` means `y * output_std + output_mean`.
#[derive(Debug, Clone, PartialEq)]
pub struct Normalisation {
    /// Per-input mean.
    pub input_mean: Vec<f64>,
    /// Per-input standard deviation (> 0).
    pub input_std: Vec<f64>,
    /// Per-output mean.
    pub output_mean: [f64; OUTPUTS],
    /// Per-output standard deviation (> 0).
    pub output_std: [f64; OUTPUTS],
}

impl Normalisation {
    /// The identity for `inputs` inputs.
    pub fn identity(inputs: usize) -> Self {
        Self {
            input_mean: vec![0.0; inputs],
            input_std: vec![1.0; inputs],
            output_mean: [0.0; OUTPUTS],
            output_std: [1.0; OUTPUTS],
        }
    }

    /// Mean and standard deviation of each column; a constant column gets std 1 so that it
    /// passes through instead of dividing by zero.
    pub fn fit(inputs: &[f64], targets: &[[f64; OUTPUTS]], n_in: usize) -> Self {
        let rows = targets.len().max(1) as f64;
        let mut n = Self::identity(n_in);
        for i in 0..n_in {
            let col = inputs.chunks_exact(n_in).map(|r| r[i]);
            let (m, s) = mean_std(col, rows);
            n.input_mean[i] = m;
            n.input_std[i] = s;
        }
        for k in 0..OUTPUTS {
            let (m, s) = mean_std(targets.iter().map(|t| t[k]), rows);
            n.output_mean[k] = m;
            n.output_std[k] = s;
        }
        n
    }

    pub(crate) fn validate(&self, inputs: usize) -> Result<(), NeuralError> {
        let bad = |name: &str, v: &[f64], len: usize, positive: bool| {
            if v.len() != len {
                return Some(format!("{name} has {} entries, expected {len}", v.len()));
            }
            v.iter()
                .any(|x| !x.is_finite() || (positive && *x <= 0.0))
                .then(|| {
                    format!(
                        "{name} must be finite{}",
                        if positive { " and > 0" } else { "" }
                    )
                })
        };
        for (name, v, len, pos) in [
            ("input_mean", &self.input_mean[..], inputs, false),
            ("input_std", &self.input_std[..], inputs, true),
            ("output_mean", &self.output_mean[..], OUTPUTS, false),
            ("output_std", &self.output_std[..], OUTPUTS, true),
        ] {
            if let Some(msg) = bad(name, v, len, pos) {
                return Err(NeuralError::InvalidSpec(msg));
            }
        }
        Ok(())
    }
}

fn mean_std(values: impl Iterator<Item = f64> + Clone, n: f64) -> (f64, f64) {
    let mean = values.clone().sum::<f64>() / n;
    let var = values.map(|v| (v - mean) * (v - mean)).sum::<f64>() / n;
    let std = var.sqrt();
    (mean, if std > 1e-12 { std } else { 1.0 })
}

/// One fully connected network. Parameters are one flat vector in PyTorch's
/// `named_parameters()` order, `[W0, b0, W1, b1, ...]`, each `W` row-major `[out, in]`, so
/// that the optimisers work element-wise on one slice and safetensors export is a copy.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Mlp {
    pub(crate) sizes: Vec<usize>,
    pub(crate) params: Vec<f64>,
    /// `(weight offset, bias offset)` of each layer in `params`.
    pub(crate) offsets: Vec<(usize, usize)>,
    /// Weights transposed (`[in, out]` per layer, same offsets as `params`' weights), so the
    /// forward pass is a sequence of contiguous `y += x_j W[:, j]` updates that vectorise.
    pub(crate) wt: Vec<f64>,
}

impl Mlp {
    /// Zero parameters of the given layer sizes.
    pub(crate) fn zeros(sizes: &[usize]) -> Self {
        let mut offsets = Vec::with_capacity(sizes.len() - 1);
        let mut n = 0;
        for w in sizes.windows(2) {
            let (i, o) = (w[0], w[1]);
            offsets.push((n, n + i * o));
            n += i * o + o;
        }
        Self {
            sizes: sizes.to_vec(),
            params: vec![0.0; n],
            offsets,
            wt: vec![0.0; n],
        }
    }

    /// PyTorch's default `nn.Linear` initialisation: weights and biases uniform in
    /// `[-1/sqrt(fan_in), 1/sqrt(fan_in))` (kaiming_uniform with a = sqrt(5)), drawn from the
    /// seeded stream in parameter order.
    pub(crate) fn init(sizes: &[usize], rng: &mut ChaCha8Rng) -> Self {
        let mut m = Self::zeros(sizes);
        for (l, &(w_off, b_off)) in m.offsets.clone().iter().enumerate() {
            let fan_in = sizes[l];
            let out = sizes[l + 1];
            let bound = 1.0 / (fan_in as f64).sqrt();
            for p in &mut m.params[w_off..b_off + out] {
                *p = (rng.random::<f64>() * 2.0 - 1.0) * bound;
            }
        }
        m.refresh();
        m
    }

    pub(crate) fn layers(&self) -> usize {
        self.offsets.len()
    }

    /// Rebuilds the transposed weights after `params` changed.
    pub(crate) fn refresh(&mut self) {
        for (l, &(w_off, _)) in self.offsets.iter().enumerate() {
            let (i_n, o_n) = (self.sizes[l], self.sizes[l + 1]);
            for o in 0..o_n {
                for i in 0..i_n {
                    self.wt[w_off + i * o_n + o] = self.params[w_off + o * i_n + i];
                }
            }
        }
    }

    /// Forward pass of normalised `x`; fills `s.h[l]` (layer outputs, the last one linear)
    /// and `s.d[l]` (activation derivatives of the hidden layers).
    #[inline]
    pub(crate) fn forward(&self, act: Activation, x: &[f64], s: &mut Scratch) {
        let last = self.layers() - 1;
        for l in 0..=last {
            let (i_n, o_n) = (self.sizes[l], self.sizes[l + 1]);
            let (w_off, b_off) = self.offsets[l];
            let (prev, rest) = s.h.split_at_mut(l);
            let input: &[f64] = if l == 0 { x } else { &prev[l - 1][..i_n] };
            let y = &mut rest[0][..o_n];
            y.copy_from_slice(&self.params[b_off..b_off + o_n]);
            for (j, &xj) in input.iter().enumerate() {
                let col = &self.wt[w_off + j * o_n..w_off + (j + 1) * o_n];
                for (yo, &w) in y.iter_mut().zip(col) {
                    *yo += xj * w;
                }
            }
            if l < last {
                let d = &mut s.d[l][..o_n];
                for (yo, dd) in y.iter_mut().zip(d.iter_mut()) {
                    let (a, da) = act.eval(*yo);
                    *yo = a;
                    *dd = da;
                }
            }
        }
    }

    /// Output of the last [`Mlp::forward`].
    #[inline]
    pub(crate) fn output<'a>(&self, s: &'a Scratch) -> &'a [f64] {
        &s.h[self.layers() - 1][..self.sizes[self.layers()]]
    }

    /// Back-propagates `delta` (d loss / d output, in `s.delta_a`) through the network of the
    /// last forward pass of `x`; adds the parameter gradient to `grad` and, when
    /// `input_grad` is given, writes d loss / d x there.
    #[inline]
    pub(crate) fn backward(
        &self,
        x: &[f64],
        s: &mut Scratch,
        mut grad: Option<&mut [f64]>,
        input_grad: Option<&mut [f64]>,
    ) {
        let last = self.layers() - 1;
        for l in (0..=last).rev() {
            let (i_n, o_n) = (self.sizes[l], self.sizes[l + 1]);
            let (w_off, b_off) = self.offsets[l];
            if let Some(g) = grad.as_deref_mut() {
                let input: &[f64] = if l == 0 { x } else { &s.h[l - 1][..i_n] };
                for o in 0..o_n {
                    let d = s.delta_a[o];
                    g[b_off + o] += d;
                    let row = &mut g[w_off + o * i_n..w_off + (o + 1) * i_n];
                    for (gw, &xi) in row.iter_mut().zip(input) {
                        *gw += d * xi;
                    }
                }
            }
            if l == 0 && input_grad.is_none() {
                break;
            }
            // delta_prev = W^T delta (rows of the row-major W, contiguous), then times
            // the activation derivative of layer l - 1.
            let next = &mut s.delta_b[..i_n];
            next.iter_mut().for_each(|v| *v = 0.0);
            for o in 0..o_n {
                let d = s.delta_a[o];
                let row = &self.params[w_off + o * i_n..w_off + (o + 1) * i_n];
                for (n, &w) in next.iter_mut().zip(row) {
                    *n += d * w;
                }
            }
            if l > 0 {
                for (n, &da) in next.iter_mut().zip(&s.d[l - 1][..i_n]) {
                    *n *= da;
                }
            }
            std::mem::swap(&mut s.delta_a, &mut s.delta_b);
        }
        if let Some(ig) = input_grad {
            ig.copy_from_slice(&s.delta_a[..self.sizes[0]]);
        }
    }
}

/// Work buffers of one network's forward and backward passes, allocated once.
#[derive(Debug, Clone, Default)]
pub(crate) struct Scratch {
    h: Vec<Vec<f64>>,
    d: Vec<Vec<f64>>,
    pub(crate) delta_a: Vec<f64>,
    delta_b: Vec<f64>,
}

impl Scratch {
    pub(crate) fn for_sizes(sizes: &[usize]) -> Self {
        let widest = sizes.iter().copied().max().unwrap_or(1);
        Self {
            h: sizes[1..].iter().map(|&n| vec![0.0; n]).collect(),
            d: sizes[1..].iter().map(|&n| vec![0.0; n]).collect(),
            delta_a: vec![0.0; widest],
            delta_b: vec![0.0; widest],
        }
    }
}

/// A trained (or freshly initialised) model: the spec, its normalisation and its networks
/// (four for per-DOF, one for joint). Inference ([`Network::predict`],
/// [`Network::predict_with_jacobian`]) allocates nothing and needs no interior mutability
/// (stack buffers; see `infer.rs`), so a `Network` is `Send + Sync`.
#[derive(Debug, Clone, PartialEq)]
pub struct Network {
    pub(crate) spec: NetworkSpec,
    pub(crate) norm: Normalisation,
    pub(crate) nets: Vec<Mlp>,
    /// The arithmetic of inference.
    pub(crate) precision: Precision,
    /// The inference layout of `nets` in `precision` (`None` for shapes the fast path does
    /// not cover); rebuilt by [`Network::refresh`] whenever `nets` change.
    pub(crate) fast: Option<infer::Fast>,
}

impl Network {
    /// A new network with PyTorch's default initialisation from the seeded ChaCha8 stream:
    /// the same spec and seed give the same weights, bit for bit.
    pub fn new(spec: NetworkSpec, norm: Normalisation, seed: u64) -> Result<Self, NeuralError> {
        use rand::SeedableRng;
        spec.validate()?;
        norm.validate(spec.inputs)?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let sizes = spec.layer_sizes();
        let (count, _) = spec.architecture.layout();
        let nets = (0..count).map(|_| Mlp::init(&sizes, &mut rng)).collect();
        Ok(Self::from_parts(spec, norm, nets))
    }

    pub(crate) fn from_parts(spec: NetworkSpec, norm: Normalisation, nets: Vec<Mlp>) -> Self {
        let mut n = Self {
            spec,
            norm,
            nets,
            precision: Precision::default(),
            fast: None,
        };
        n.refresh();
        n
    }

    /// Rebuilds the inference layout after the parameters changed.
    pub(crate) fn refresh(&mut self) {
        self.fast = infer::Fast::build(
            &self.nets,
            self.spec.architecture,
            self.spec.activation,
            self.precision,
        );
    }

    /// The same network inferring in `precision` (see [`Precision`]); the parameters are
    /// unchanged.
    #[must_use]
    pub fn with_precision(mut self, precision: Precision) -> Self {
        if self.precision != precision {
            self.precision = precision;
            self.refresh();
        }
        self
    }

    /// The arithmetic of inference.
    pub fn precision(&self) -> Precision {
        self.precision
    }

    /// The shape.
    pub fn spec(&self) -> &NetworkSpec {
        &self.spec
    }

    /// The normalisation.
    pub fn normalisation(&self) -> &Normalisation {
        &self.norm
    }

    /// Replaces the normalisation (training fits it to the data before the first step).
    pub fn set_normalisation(&mut self, norm: Normalisation) -> Result<(), NeuralError> {
        norm.validate(self.spec.inputs)?;
        self.norm = norm;
        Ok(())
    }

    /// Number of trainable parameters.
    pub fn parameter_count(&self) -> usize {
        self.nets.iter().map(|n| n.params.len()).sum()
    }

    /// Every parameter, networks in order, each in PyTorch's `named_parameters()` order.
    pub fn parameters(&self) -> Vec<f64> {
        self.nets
            .iter()
            .flat_map(|n| n.params.iter().copied())
            .collect()
    }

    /// Accelerations `[u_dot, v_dot, w_dot, r_dot]` (m/s^2, rad/s^2) for raw inputs
    /// `(u, v, w, r, thrust...)`. Panics if `input.len() != spec().inputs`.
    pub fn predict(&self, input: &[f64]) -> [f64; OUTPUTS] {
        let mut out = [0.0; OUTPUTS];
        self.eval(input, &mut out, None);
        out
    }

    /// Like [`Network::predict`], and writes the exact Jacobian d output / d input (row-major
    /// `OUTPUTS x inputs`, raw units) into `jacobian` (length at least `4 * inputs`).
    /// Reverse mode: one backward pass per network output, no allocation.
    pub fn predict_with_jacobian(&self, input: &[f64], jacobian: &mut [f64]) -> [f64; OUTPUTS] {
        let mut out = [0.0; OUTPUTS];
        self.eval(input, &mut out, Some(jacobian));
        out
    }

    fn eval(&self, input: &[f64], out: &mut [f64; OUTPUTS], jac: Option<&mut [f64]>) {
        let n_in = self.spec.inputs;
        assert_eq!(input.len(), n_in, "network expects {n_in} inputs");
        let x = self.normalised(input);
        let (_, outs) = self.spec.architecture.layout();
        let act = self.spec.activation;
        let mut raw = [0.0; OUTPUTS];
        match jac {
            None => infer::run(
                self.fast.as_ref(),
                &self.nets,
                act,
                outs,
                &x[..n_in],
                &mut raw,
                None,
            ),
            Some(j) => {
                let mut rows = [[0.0; MAX_INPUTS]; OUTPUTS];
                infer::run(
                    self.fast.as_ref(),
                    &self.nets,
                    act,
                    outs,
                    &x[..n_in],
                    &mut raw,
                    Some(&mut rows),
                );
                self.jacobian_from(&rows, j);
            }
        }
        *out = self.outputs_from(&raw);
    }

    fn normalised(&self, input: &[f64]) -> [f64; MAX_INPUTS] {
        let mut x = [0.0; MAX_INPUTS];
        for (i, v) in input.iter().enumerate() {
            x[i] = (v - self.norm.input_mean[i]) / self.norm.input_std[i];
        }
        x
    }

    /// Raw-unit Jacobian (row-major `OUTPUTS x inputs`) from the normalised gradients.
    fn jacobian_from(&self, rows: &infer::Rows, j: &mut [f64]) {
        let n_in = self.spec.inputs;
        for (dof, row) in rows.iter().enumerate() {
            let scale = self.norm.output_std[dof];
            for i in 0..n_in {
                j[dof * n_in + i] = row[i] * scale / self.norm.input_std[i];
            }
        }
    }

    fn outputs_from(&self, raw: &[f64; OUTPUTS]) -> [f64; OUTPUTS] {
        std::array::from_fn(|dof| raw[dof] * self.norm.output_std[dof] + self.norm.output_mean[dof])
    }

    /// [`Network::predict_with_jacobian`] for several inputs of a network with 8 inputs
    /// (the thrust models the filter runs), bit for bit the same values: `out[i]` and
    /// `jacobian[i]` for `inputs[i]`. The fast path evaluates them in groups that load each
    /// weight block once for all of them (`infer::Fast::eval_batch`); no allocation.
    pub(crate) fn predict_with_jacobian_batch(
        &self,
        inputs: &[[f64; 8]],
        out: &mut [[f64; OUTPUTS]],
        jacobian: &mut [[f64; OUTPUTS * 8]],
    ) {
        assert!(inputs.len() == out.len() && inputs.len() == jacobian.len());
        let Some(fast) = self.fast.as_ref().filter(|_| self.spec.inputs == infer::NI) else {
            for ((x, o), j) in inputs.iter().zip(out.iter_mut()).zip(jacobian.iter_mut()) {
                *o = self.predict_with_jacobian(x, j);
            }
            return;
        };
        const CHUNK: usize = 16;
        let mut xs = [[0.0; infer::NI]; CHUNK];
        let mut raw = [[0.0; OUTPUTS]; CHUNK];
        let mut rows = [[[0.0; MAX_INPUTS]; OUTPUTS]; CHUNK];
        for ((inputs, out), jacobian) in inputs
            .chunks(CHUNK)
            .zip(out.chunks_mut(CHUNK))
            .zip(jacobian.chunks_mut(CHUNK))
        {
            let n = inputs.len();
            for (x, input) in xs.iter_mut().zip(inputs) {
                x.copy_from_slice(&self.normalised(input)[..infer::NI]);
            }
            fast.eval_batch(&xs[..n], &mut raw[..n], &mut rows[..n]);
            for i in 0..n {
                out[i] = self.outputs_from(&raw[i]);
                self.jacobian_from(&rows[i], &mut jacobian[i]);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn precision_names_round_trip_and_bad_names_are_refused() {
        for p in [Precision::F64, Precision::F32] {
            assert_eq!(p.to_string().parse::<Precision>().unwrap(), p);
        }
        let err = "f16".parse::<Precision>().unwrap_err().to_string();
        assert_eq!(err, "unknown precision \"f16\" (expected f64 or f32)");
        // A network keeps its parameters across precisions; only the inference changes.
        let net = Network::new(NetworkSpec::default(), Normalisation::identity(8), 1).unwrap();
        assert_eq!(net.precision(), Precision::F64);
        let single = net.clone().with_precision(Precision::F32);
        assert_eq!(single.nets, net.nets);
        let x = [0.3, -0.2, 0.1, 0.05, 0.4, -0.3, 0.2, 0.1];
        let (a, b) = (net.predict(&x), single.predict(&x));
        assert_ne!(a, b, "f32 really rounds");
        for k in 0..OUTPUTS {
            assert!(
                (a[k] - b[k]).abs() < 1e-5 * (1.0 + a[k].abs()),
                "{a:?} {b:?}"
            );
        }
        assert_eq!(single.with_precision(Precision::F64), net);
    }
}
