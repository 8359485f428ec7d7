//! Dense networks with a hand-written forward/backward on faer matmuls.
//!
//! Why not candle: candle-nn allocates per op, and for MLPs of these sizes on two CPU cores its
//! training steps were slower than a faer forward/backward when this crate was written (no
//! command here reproduces that comparison; `hdsac bench train` measures this crate's H-DSAC
//! step against a plain matmul's rate). Here every buffer is preallocated and reused, matmuls run
//! single-threaded (faer splitting one matmul of these sizes over two threads loses; H-DSAC
//! instead runs its two critics side by side, `hdsac::both`), and the layout is row-major
//! `[rows, features]` with weights `[out, in]` (the PyTorch/candle convention, so the
//! safetensors checkpoints load into candle `Linear` layers unchanged).

use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};
use rand::Rng;

/// Hidden-layer activation.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Activation {
    /// GELU, tanh approximation `0.5 x (1 + tanh(sqrt(2/pi) (x + 0.044715 x^3)))`. Chosen over
    /// the erf form (PyTorch's default, |difference| < 1e-3) because std has no stable `erf`
    /// and the rational tanh below vectorises.
    Gelu,
    Relu,
}

/// Rational approximation of tanh (the 13/6 form used by Eigen), accurate to a few f32 ulp,
/// branch-free so the element loops auto-vectorise; `f32::tanh` is ~10x slower here.
#[inline]
#[must_use]
pub fn fast_tanh(x: f32) -> f32 {
    const A1: f32 = 4.893_524_6e-3;
    const A3: f32 = 6.372_619_3e-4;
    const A5: f32 = 1.485_722_4e-5;
    const A7: f32 = 5.122_297e-8;
    const A9: f32 = -8.604_672e-11;
    const A11: f32 = 2.000_188e-13;
    const A13: f32 = -2.760_768_5e-16;
    const B0: f32 = 4.893_525e-3;
    const B2: f32 = 2.268_434_7e-3;
    const B4: f32 = 1.185_347e-4;
    const B6: f32 = 1.198_258_4e-6;
    let x = x.clamp(-7.905_311, 7.905_311);
    let x2 = x * x;
    let p = x2 * (x2 * (x2 * (x2 * (x2 * (x2 * A13 + A11) + A9) + A7) + A5) + A3) + A1;
    let q = x2 * (x2 * (x2 * B6 + B4) + B2) + B0;
    x * p / q
}

const GELU_K: f32 = 0.797_884_6; // sqrt(2/pi)
const GELU_C: f32 = 0.044_715;

/// The tanh inside GELU at `x`.
#[inline]
fn gelu_tanh(x: f32) -> f32 {
    fast_tanh(GELU_K * (x + GELU_C * x * x * x))
}

/// GELU's derivative at `x` given `t = gelu_tanh(x)` (kept from the forward pass).
#[inline]
fn gelu_grad(x: f32, t: f32) -> f32 {
    0.5 * (1.0 + t) + 0.5 * x * (1.0 - t * t) * GELU_K * (1.0 + 3.0 * GELU_C * x * x)
}

/// Where one layer's weight `[out, in]` and bias `[out]` live in the flat parameter vector.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LayerSpec {
    pub inputs: usize,
    pub outputs: usize,
    pub weight: usize,
    pub bias: usize,
}

/// A multi-layer perceptron: linear layers with `activation` between them, linear output.
///
/// Parameters and gradients are single flat vectors so Adam and Polyak averaging are one
/// loop each. Forward keeps every layer's pre-activation and output for the backward pass;
/// the workspaces grow to the largest row count seen and are then reused.
#[derive(Clone, Debug)]
pub struct Mlp {
    sizes: Vec<usize>,
    activation: Activation,
    /// Fixed map of the leading input columns, applied before the first layer.
    input_norm: Option<InputNorm>,
    layers: Vec<LayerSpec>,
    pub params: Vec<f32>,
    pub grads: Vec<f32>,
    rows: usize,
    /// `acts[0]` = input, `acts[l + 1]` = output of layer `l` (after the activation for hidden
    /// layers), `pre[l]` = pre-activation of hidden layer `l`.
    acts: Vec<Vec<f32>>,
    pre: Vec<Vec<f32>>,
    /// GELU's inner tanh of each pre-activation, so backward does not evaluate it again.
    gelu_t: Vec<Vec<f32>>,
    delta: Vec<f32>,
    delta_prev: Vec<f32>,
}

/// A fixed (untrained) affine map of the first `shift.len()` input columns,
/// `x' = (x - shift) * scale`: observation standardisation in front of a network. Columns past
/// it (a critic's action) pass unchanged; input gradients of mapped columns are with respect to
/// the mapped values.
#[derive(Clone, Debug, PartialEq)]
pub struct InputNorm {
    pub shift: Vec<f32>,
    pub scale: Vec<f32>,
}

impl InputNorm {
    /// The map that changes nothing.
    #[must_use]
    pub fn identity(cols: usize) -> Self {
        Self {
            shift: vec![0.0; cols],
            scale: vec![1.0; cols],
        }
    }

    /// Mean and standard deviation of each column over `rows` (each at least `cols` long), the
    /// deviation raised to `std_floor` so that a column that barely varied in the sample is not
    /// blown up later; no rows give the identity.
    pub fn fit<'a>(rows: impl Iterator<Item = &'a [f32]>, cols: usize, std_floor: f32) -> Self {
        Self::fit_sharing_tail(rows, cols, std_floor, 0)
    }

    /// As [`InputNorm::fit`], but the last `shared_tail` of the `cols` columns (all of them if
    /// fewer) get one mean and deviation: those of every value in them, as if they were one
    /// column. For the rays of one lidar: each ray keeps the sensor's scale, so an object gives
    /// the same input change on whichever ray it appears, however rarely that ray saw one in
    /// the sample.
    pub fn fit_sharing_tail<'a>(
        rows: impl Iterator<Item = &'a [f32]>,
        cols: usize,
        std_floor: f32,
        shared_tail: usize,
    ) -> Self {
        let mut n = 0u64;
        let mut sum = vec![0.0f64; cols];
        let mut sq = vec![0.0f64; cols];
        for row in rows {
            n += 1;
            for ((s, q), &x) in sum.iter_mut().zip(&mut sq).zip(row) {
                let x = f64::from(x);
                *s += x;
                *q += x * x;
            }
        }
        if n == 0 {
            return Self::identity(cols);
        }
        let first_shared = cols - shared_tail.min(cols);
        if first_shared < cols {
            // One column of n * width values: every shared column holds the totals.
            let width = (cols - first_shared) as f64;
            let (s, q) = (
                sum[first_shared..].iter().sum::<f64>() / width,
                sq[first_shared..].iter().sum::<f64>() / width,
            );
            sum[first_shared..].fill(s);
            sq[first_shared..].fill(q);
        }
        let nf = n as f64;
        let floor = f64::from(std_floor.max(f32::MIN_POSITIVE));
        let (shift, scale) = sum
            .iter()
            .zip(&sq)
            .map(|(&s, &q)| {
                let mean = s / nf;
                let var = (q / nf - mean * mean).max(0.0);
                (mean as f32, (1.0 / var.sqrt().max(floor)) as f32)
            })
            .unzip();
        Self { shift, scale }
    }

    /// Maps the leading columns of every `width`-wide row of `x` in place.
    fn apply(&self, x: &mut [f32], width: usize) {
        let cols = self.shift.len().min(width);
        for row in x.chunks_exact_mut(width) {
            for ((v, &m), &k) in row[..cols].iter_mut().zip(&self.shift).zip(&self.scale) {
                *v = (*v - m) * k;
            }
        }
    }
}

impl Mlp {
    /// `sizes = [in, hidden.., out]`; weights and biases drawn from U(-1/sqrt(in), 1/sqrt(in))
    /// (the PyTorch `Linear` default).
    #[must_use]
    pub fn new(sizes: &[usize], activation: Activation, rng: &mut impl Rng) -> Self {
        let mut layers = Vec::new();
        let mut n = 0;
        for w in sizes.windows(2) {
            let (i, o) = (w[0], w[1]);
            layers.push(LayerSpec {
                inputs: i,
                outputs: o,
                weight: n,
                bias: n + i * o,
            });
            n += i * o + o;
        }
        let mut params = vec![0.0; n];
        for l in &layers {
            let bound = 1.0 / (l.inputs as f32).sqrt();
            for p in &mut params[l.weight..l.bias + l.outputs] {
                *p = rng.random_range(-bound..bound);
            }
        }
        Self {
            sizes: sizes.to_vec(),
            activation,
            input_norm: None,
            grads: vec![0.0; n],
            params,
            layers,
            rows: 0,
            acts: vec![Vec::new(); sizes.len()],
            pre: vec![Vec::new(); sizes.len().saturating_sub(2)],
            gelu_t: vec![Vec::new(); sizes.len().saturating_sub(2)],
            delta: Vec::new(),
            delta_prev: Vec::new(),
        }
    }

    /// Puts `norm` in front of the first layer (`None`: inputs go in as given).
    pub fn set_input_norm(&mut self, norm: Option<InputNorm>) {
        self.input_norm = norm;
    }

    #[must_use]
    pub fn input_norm(&self) -> Option<&InputNorm> {
        self.input_norm.as_ref()
    }

    #[must_use]
    pub fn sizes(&self) -> &[usize] {
        &self.sizes
    }
    #[must_use]
    pub fn layers(&self) -> &[LayerSpec] {
        &self.layers
    }
    #[must_use]
    pub fn activation(&self) -> Activation {
        self.activation
    }
    #[must_use]
    pub fn input_dim(&self) -> usize {
        self.sizes[0]
    }
    #[must_use]
    pub fn output_dim(&self) -> usize {
        self.sizes[self.sizes.len() - 1]
    }
    #[must_use]
    pub fn num_params(&self) -> usize {
        self.params.len()
    }

    /// Multiply-adds of one row through the network.
    #[must_use]
    pub fn macs_per_row(&self) -> usize {
        self.layers.iter().map(|l| l.inputs * l.outputs).sum()
    }

    fn ensure_rows(&mut self, rows: usize) {
        if rows == self.rows {
            return;
        }
        for (k, a) in self.acts.iter_mut().enumerate() {
            a.resize(rows * self.sizes[k], 0.0);
        }
        for (k, (p, t)) in self.pre.iter_mut().zip(&mut self.gelu_t).enumerate() {
            p.resize(rows * self.sizes[k + 1], 0.0);
            t.resize(rows * self.sizes[k + 1], 0.0);
        }
        let widest = self.sizes.iter().copied().max().unwrap_or(0);
        self.delta.resize(rows * widest, 0.0);
        self.delta_prev.resize(rows * widest, 0.0);
        self.rows = rows;
    }

    /// The input workspace for `rows` rows, to be filled before [`Mlp::forward_filled`]; this
    /// lets callers assemble e.g. `[obs, action]` rows in place without an extra copy.
    pub fn input_mut(&mut self, rows: usize) -> &mut [f32] {
        self.ensure_rows(rows);
        &mut self.acts[0]
    }

    /// Forward pass of `input` (`rows x in`, row-major); returns the `rows x out` output.
    pub fn forward(&mut self, input: &[f32], rows: usize) -> &[f32] {
        let n = rows * self.sizes[0];
        self.input_mut(rows).copy_from_slice(&input[..n]);
        self.forward_filled()
    }

    /// Forward pass of the rows already written through [`Mlp::input_mut`].
    pub fn forward_filled(&mut self) -> &[f32] {
        let rows = self.rows;
        if let Some(norm) = &self.input_norm {
            let width = self.sizes[0];
            norm.apply(&mut self.acts[0][..rows * width], width);
        }
        let nl = self.layers.len();
        for (l, spec) in self.layers.iter().enumerate() {
            let (head, tail) = self.acts.split_at_mut(l + 1);
            let x = &head[l];
            let y = &mut tail[0];
            let (i, o) = (spec.inputs, spec.outputs);
            let bias = &self.params[spec.bias..spec.bias + o];
            // Fused bias: start the output at the bias and accumulate the product into it.
            for r in 0..rows {
                y[r * o..(r + 1) * o].copy_from_slice(bias);
            }
            let w = MatRef::from_row_major_slice(&self.params[spec.weight..spec.bias], o, i);
            matmul(
                MatMut::from_row_major_slice_mut(y, rows, o),
                Accum::Add,
                MatRef::from_row_major_slice(x, rows, i),
                w.transpose(),
                1.0f32,
                Par::Seq,
            );
            if l + 1 < nl {
                // One pass keeps the pre-activation for backward and activates in place.
                let pre = &mut self.pre[l];
                match self.activation {
                    Activation::Gelu => {
                        let ts = &mut self.gelu_t[l];
                        for ((v, p), t) in y.iter_mut().zip(pre.iter_mut()).zip(ts.iter_mut()) {
                            let x = *v;
                            *p = x;
                            *t = gelu_tanh(x);
                            *v = 0.5 * x * (1.0 + *t);
                        }
                    }
                    Activation::Relu => y.iter_mut().zip(pre.iter_mut()).for_each(|(v, p)| {
                        *p = *v;
                        *v = v.max(0.0);
                    }),
                }
            }
        }
        &self.acts[nl]
    }

    /// The output of the last forward pass.
    #[must_use]
    pub fn output(&self) -> &[f32] {
        &self.acts[self.layers.len()]
    }

    /// Sets every gradient to zero.
    pub fn zero_grad(&mut self) {
        self.grads.iter_mut().for_each(|g| *g = 0.0);
    }

    /// Backward pass of the last forward: `d_out` = dL/d(output) (`rows x out`). Adds the
    /// parameter gradients into `grads` when `param_grads`, and writes dL/d(input) into
    /// `input_grad` when given (the policy loss needs dQ/da but not the critic's gradients).
    pub fn backward(&mut self, d_out: &[f32], param_grads: bool, input_grad: Option<&mut [f32]>) {
        let rows = self.rows;
        let nl = self.layers.len();
        let out = self.sizes[nl];
        self.delta[..rows * out].copy_from_slice(&d_out[..rows * out]);
        let want_input = input_grad.is_some();
        for l in (0..nl).rev() {
            let spec = self.layers[l];
            let (i, o) = (spec.inputs, spec.outputs);
            let delta = &self.delta[..rows * o];
            if param_grads {
                let (gw, gb) = self.grads[spec.weight..spec.bias + o].split_at_mut(i * o);
                matmul(
                    MatMut::from_row_major_slice_mut(gw, o, i),
                    Accum::Add,
                    MatRef::from_row_major_slice(delta, rows, o).transpose(),
                    MatRef::from_row_major_slice(&self.acts[l], rows, i),
                    1.0f32,
                    Par::Seq,
                );
                for r in 0..rows {
                    for (g, d) in gb.iter_mut().zip(&delta[r * o..(r + 1) * o]) {
                        *g += d;
                    }
                }
            }
            if l == 0 && !want_input {
                break;
            }
            let dx = &mut self.delta_prev[..rows * i];
            matmul(
                MatMut::from_row_major_slice_mut(dx, rows, i),
                Accum::Replace,
                MatRef::from_row_major_slice(delta, rows, o),
                MatRef::from_row_major_slice(&self.params[spec.weight..spec.bias], o, i),
                1.0f32,
                Par::Seq,
            );
            if l > 0 {
                let pre = &self.pre[l - 1];
                match self.activation {
                    Activation::Gelu => dx
                        .iter_mut()
                        .zip(pre)
                        .zip(&self.gelu_t[l - 1])
                        .for_each(|((d, &z), &t)| *d *= gelu_grad(z, t)),
                    Activation::Relu => dx.iter_mut().zip(pre).for_each(|(d, &z)| {
                        if z <= 0.0 {
                            *d = 0.0;
                        }
                    }),
                }
            }
            std::mem::swap(&mut self.delta, &mut self.delta_prev);
        }
        if let Some(g) = input_grad {
            let i = self.sizes[0];
            g[..rows * i].copy_from_slice(&self.delta[..rows * i]);
        }
    }

    /// FLOPs (2 per multiply-add) of a forward pass of `rows` rows.
    #[must_use]
    pub fn forward_flops(&self, rows: usize) -> u64 {
        2 * (rows * self.macs_per_row()) as u64
    }

    /// FLOPs of a backward pass: dW for every layer when `param_grads`, dX for every layer but
    /// the first unless `input_grad`.
    #[must_use]
    pub fn backward_flops(&self, rows: usize, param_grads: bool, input_grad: bool) -> u64 {
        let mut macs = 0;
        for (l, s) in self.layers.iter().enumerate() {
            if param_grads {
                macs += s.inputs * s.outputs;
            }
            if l > 0 || input_grad {
                macs += s.inputs * s.outputs;
            }
        }
        2 * (rows * macs) as u64
    }
}

/// `target <- (1 - tau) target + tau online` (Polyak averaging of target networks).
pub fn polyak(target: &mut Mlp, online: &Mlp, tau: f32) {
    for (t, o) in target.params.iter_mut().zip(&online.params) {
        *t += tau * (o - *t);
    }
}

/// Adam with bias correction (Kingma & Ba), one instance per parameter vector.
#[derive(Clone, Debug, PartialEq)]
pub struct Adam {
    pub lr: f32,
    pub beta1: f32,
    pub beta2: f32,
    pub eps: f32,
    /// Decoupled weight decay (AdamW): every step first shrinks each parameter by
    /// `lr * weight_decay` of itself; 0 = plain Adam.
    pub weight_decay: f32,
    pub m: Vec<f32>,
    pub v: Vec<f32>,
    /// Number of steps taken.
    pub t: u64,
}

impl Adam {
    #[must_use]
    pub fn new(n: usize, lr: f32) -> Self {
        Self {
            lr,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            weight_decay: 0.0,
            m: vec![0.0; n],
            v: vec![0.0; n],
            t: 0,
        }
    }

    /// One update of `params` with `grads`.
    pub fn step(&mut self, params: &mut [f32], grads: &[f32]) {
        self.t += 1;
        let t = self.t as i32;
        let (b1, b2) = (self.beta1, self.beta2);
        // Bias corrections in f64: beta^t underflows gracefully and stays exact for small t.
        let c1 = (1.0 - f64::from(b1).powi(t)) as f32;
        let c2 = (1.0 - f64::from(b2).powi(t)) as f32;
        let step = self.lr / c1;
        let c2s = c2.sqrt();
        let keep = 1.0 - self.lr * self.weight_decay;
        for (((p, &g), m), v) in params
            .iter_mut()
            .zip(grads)
            .zip(self.m.iter_mut())
            .zip(self.v.iter_mut())
        {
            *m = b1 * *m + (1.0 - b1) * g;
            *v = b2 * *v + (1.0 - b2) * g * g;
            *p = keep * *p - step * *m / (v.sqrt() / c2s + self.eps);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn input_norm_fit_by_hand() {
        // Column 0: 1, 3, 5 -> mean 3, population variance (4 + 0 + 4) / 3, deviation 1.632993;
        // column 1 never varies -> the floor 0.5; column 2 is past `cols` and not fitted.
        let rows: [&[f32]; 3] = [&[1.0, 10.0, 7.0], &[3.0, 10.0, 8.0], &[5.0, 10.0, 9.0]];
        let n = InputNorm::fit(rows.into_iter(), 2, 0.5);
        assert_eq!(n.shift.len(), 2);
        assert!((n.shift[0] - 3.0).abs() < 1e-6 && (n.shift[1] - 10.0).abs() < 1e-6);
        assert!(
            (n.scale[0] - 1.0 / 1.632_993).abs() < 1e-5,
            "{}",
            n.scale[0]
        );
        assert!((n.scale[1] - 2.0).abs() < 1e-6);
        assert_eq!(
            InputNorm::fit(std::iter::empty(), 2, 0.5),
            InputNorm::identity(2)
        );
    }

    #[test]
    fn input_norm_shared_tail_by_hand() {
        // Columns 1 and 2 shared: values 10, 10, 10, 7, 8, 9 -> mean 9, population variance
        // (1 + 1 + 1 + 4 + 1 + 0) / 6 = 4/3, deviation 1.154701; column 0 as alone (above).
        let rows: [&[f32]; 3] = [&[1.0, 10.0, 7.0], &[3.0, 10.0, 8.0], &[5.0, 10.0, 9.0]];
        let n = InputNorm::fit_sharing_tail(rows.into_iter(), 3, 0.5, 2);
        assert!((n.shift[0] - 3.0).abs() < 1e-6);
        assert!((n.scale[0] - 1.0 / 1.632_993).abs() < 1e-5);
        for c in 1..3 {
            assert!((n.shift[c] - 9.0).abs() < 1e-6, "{:?}", n.shift);
            assert!((n.scale[c] - 1.0 / 1.154_701).abs() < 1e-5, "{:?}", n.scale);
        }
        // A tail longer than the columns shares them all; a tail of 0 is `fit`.
        let all = InputNorm::fit_sharing_tail(rows.into_iter(), 2, 0.5, 9);
        assert_eq!(all.shift, vec![6.5, 6.5]);
        assert_eq!(
            InputNorm::fit_sharing_tail(rows.into_iter(), 3, 0.5, 0),
            InputNorm::fit(rows.into_iter(), 3, 0.5)
        );
    }

    #[test]
    fn input_norm_maps_only_the_leading_columns() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let mut plain = Mlp::new(&[3, 4, 2], Activation::Gelu, &mut rng);
        let mut mapped = plain.clone();
        let norm = InputNorm {
            shift: vec![0.5, -1.0],
            scale: vec![2.0, 0.25],
        };
        mapped.set_input_norm(Some(norm));
        let x = [1.5f32, 3.0, 0.7, -0.5, 1.0, -2.0];
        // By hand: (1.5 - 0.5) * 2 = 2, (3 + 1) * 0.25 = 1; the third column passes.
        let by_hand = [2.0f32, 1.0, 0.7, -2.0, 0.5, -2.0];
        let want = plain.forward(&by_hand, 2).to_vec();
        assert_eq!(mapped.forward(&x, 2), want.as_slice());
        assert_ne!(plain.forward(&x, 2), want.as_slice());
    }

    #[test]
    fn fast_tanh_matches_std() {
        let mut worst = 0.0f32;
        for k in -2000..=2000 {
            let x = k as f32 * 0.01;
            worst = worst.max((fast_tanh(x) - x.tanh()).abs());
        }
        assert!(worst < 2e-6, "{worst}");
    }

    /// Loss = sum(output * c) for fixed c, so dL/d(output) = c; compared with central finite
    /// differences in f64 on the parameters and on the inputs.
    #[allow(clippy::needless_range_loop)]
    fn check_grads(act: Activation) {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut net = Mlp::new(&[4, 5, 6, 3], act, &mut rng);
        let rows = 3;
        let x: Vec<f32> = (0..rows * 4).map(|_| rng.random_range(-1.0..1.0)).collect();
        let c: Vec<f32> = (0..rows * 3).map(|_| rng.random_range(-1.0..1.0)).collect();
        let loss = |net: &mut Mlp, x: &[f32]| -> f64 {
            net.forward(x, rows)
                .iter()
                .zip(&c)
                .map(|(&o, &c)| f64::from(o) * f64::from(c))
                .sum()
        };
        net.forward(&x, rows);
        net.zero_grad();
        let mut dx = vec![0.0; rows * 4];
        net.backward(&c, true, Some(&mut dx));
        let analytic = net.grads.clone();
        let h = 1e-2f32;
        let mut worst = 0.0f64;
        for k in 0..net.params.len() {
            let p0 = net.params[k];
            net.params[k] = p0 + h;
            let up = loss(&mut net, &x);
            net.params[k] = p0 - h;
            let dn = loss(&mut net, &x);
            net.params[k] = p0;
            let fd = (up - dn) / (2.0 * f64::from(h));
            worst = worst.max((fd - f64::from(analytic[k])).abs() / (1e-2 + fd.abs()));
        }
        let mut xp = x.clone();
        for k in 0..x.len() {
            xp[k] = x[k] + h;
            let up = loss(&mut net, &xp);
            xp[k] = x[k] - h;
            let dn = loss(&mut net, &xp);
            xp[k] = x[k];
            let fd = (up - dn) / (2.0 * f64::from(h));
            worst = worst.max((fd - f64::from(dx[k])).abs() / (1e-2 + fd.abs()));
        }
        assert!(worst < 2e-2, "{act:?}: worst relative error {worst}");
    }

    #[test]
    fn gelu_mlp_gradients_match_finite_differences() {
        check_grads(Activation::Gelu);
    }

    #[test]
    fn relu_mlp_gradients_match_finite_differences() {
        check_grads(Activation::Relu);
    }

    #[test]
    fn forward_matches_naive() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut net = Mlp::new(&[3, 4, 2], Activation::Gelu, &mut rng);
        let x = [0.3f32, -0.7, 1.1, 0.0, 0.5, -0.2];
        let out = net.forward(&x, 2).to_vec();
        let l = net.layers().to_vec();
        for r in 0..2 {
            let mut h = [0.0f32; 4];
            for (o, hv) in h.iter_mut().enumerate() {
                let mut z = net.params[l[0].bias + o];
                for i in 0..3 {
                    z += net.params[l[0].weight + o * 3 + i] * x[r * 3 + i];
                }
                // Exact-tanh GELU: checks the fast tanh inside the layer too.
                *hv = 0.5 * z * (1.0 + (GELU_K * (z + GELU_C * z * z * z)).tanh());
            }
            for o in 0..2 {
                let mut z = net.params[l[1].bias + o];
                for (i, hv) in h.iter().enumerate() {
                    z += net.params[l[1].weight + o * 4 + i] * hv;
                }
                assert!((z - out[r * 2 + o]).abs() < 1e-5);
            }
        }
    }

    #[test]
    fn adam_first_steps_match_hand_computation() {
        // Step 1: m = 0.1 g, v = 0.001 g^2; m_hat = g, v_hat = g^2, so p -= lr * g / (|g| + eps)
        // = lr * sign(g) (up to eps). Step 2 with the same g gives the same move again.
        let mut a = Adam::new(2, 0.1);
        let mut p = [1.0f32, -1.0];
        a.step(&mut p, &[0.5, -2.0]);
        assert!(
            (p[0] - 0.9).abs() < 1e-6 && (p[1] + 0.9).abs() < 1e-6,
            "{p:?}"
        );
        a.step(&mut p, &[0.5, -2.0]);
        assert!(
            (p[0] - 0.8).abs() < 1e-6 && (p[1] + 0.8).abs() < 1e-6,
            "{p:?}"
        );
        // Step 3 with g = 0 after two steps of g = 0.5: m = 0.81*0.095.., hand-computed:
        // m2 = 0.095, v2 = 0.00049975 (g=0.5: v1 = 0.00025, v2 = 0.999*0.00025 + 0.00025).
        // m3 = 0.0855, v3 = 0.999*0.00049975 = 0.000499250; m_hat = 0.0855/0.271 = 0.315498,
        // v_hat = 0.000499250/0.002997001 = 0.166583, sqrt = 0.408146; move = 0.1*0.773004.
        a.step(&mut p, &[0.0, 0.0]);
        assert!((p[0] - (0.8 - 0.077_300_4)).abs() < 2e-6, "{}", p[0]);
    }

    #[test]
    fn adamw_decay_shrinks_by_lr_times_decay_before_the_adam_move() {
        // No gradient: m = v = 0, so Adam moves nothing and only the decay acts:
        // p <- (1 - 0.1 * 0.5) p = 0.95 p per step, 0.95^3 = 0.857375 after three.
        let mut a = Adam::new(2, 0.1);
        a.weight_decay = 0.5;
        let mut p = [2.0f32, -4.0];
        for _ in 0..3 {
            a.step(&mut p, &[0.0, 0.0]);
        }
        assert!((p[0] - 2.0 * 0.857_375).abs() < 1e-6, "{p:?}");
        assert!((p[1] + 4.0 * 0.857_375).abs() < 1e-6, "{p:?}");
        // With a gradient, step 1 is the decayed parameter minus lr * sign(g): 0.95 * 2 - 0.1.
        let mut b = Adam::new(1, 0.1);
        b.weight_decay = 0.5;
        let mut q = [2.0f32];
        b.step(&mut q, &[3.0]);
        assert!((q[0] - 1.8).abs() < 1e-6, "{q:?}");
    }
}
