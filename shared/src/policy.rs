//! The policy network's inference, shared by the actor process and the learner.
//!
//! The learner publishes its actor as ONE flat `f32` vector; this module says where every tensor sits in it
//! ([`PolicyLayout`]: names, shapes, offsets and a hash of all of them) and runs the forward pass on it
//! ([`Policy`]): eval-mode BatchRenorm (running statistics), Dense -> ReLU -> BatchRenorm blocks, and a head
//! giving the squashed Gaussian's mean and log_std. The actor then acts with tanh(mean) (deterministic) or
//! tanh(mean + std * eps) (stochastic). Because both processes run this code, a layout mismatch is caught by
//! the hash, not by a silently wrong policy.
//!
//! Tensor names: `bn0.*` normalises the observation, block `k` (from 1) is `fc{k}.weight` `[in, out]` (row
//! major, so `z = x W + b`), `fc{k}.bias`, then `bn{k}.scale|bias|mean|var`; `head.weight` is
//! `[hidden, 2 * action_dim]` with the mean's columns first, then log_std's. Without normalisation (SAC) the
//! `bn*` tensors are absent.

use rand::Rng;

use crate::features::InputFeatures;
use crate::observation::ObservationLayout;

/// The architecture of a policy network: enough to derive its layout.
#[derive(Clone, Debug, PartialEq)]
pub struct PolicyArch {
    /// Width of the network's input: the observation's length when `features` is raw, else the features'.
    pub obs_dim: usize,
    /// What the policy observes: the task's layout, which `obs_dim` must then fit. `None` is a bare network
    /// over `obs_dim` raw values (the learner's inner networks, tests); a policy file always names its layout.
    pub observation: Option<ObservationLayout>,
    /// The transform from an observation to the network's input (`crate::features`).
    pub features: InputFeatures,
    pub action_dim: usize,
    pub hidden: Vec<usize>,
    /// BatchRenorm on the input and after every ReLU (CrossQ) or none (SAC).
    pub batch_norm: bool,
    /// The epsilon added to the running variance in eval-mode normalisation.
    pub bn_eps: f32,
    pub log_std_min: f32,
    pub log_std_max: f32,
}

impl PolicyArch {
    /// The actor a run's config trains and deploys: `learner.algo`'s actor widths and normalisation,
    /// `learner.log_std_*`, `learner.input_features` over `task.observation`. The learner and the actor process
    /// both derive the policy from here, so they cannot disagree.
    pub fn from_config(config: &crate::config::Config) -> Self {
        let learner = &config.learner;
        let (hidden, batch_norm, bn_eps) = match learner.algo {
            crate::config::Algo::CrossQ => {
                let c = &learner.crossq;
                (vec![c.actor_width; c.actor_layers], true, c.brn_eps as f32)
            }
            crate::config::Algo::Sac => {
                let s = &learner.sac;
                (vec![s.actor_width; s.actor_layers], false, UNUSED_BN_EPS)
            }
        };
        let observation = config.task.observation.clone();
        Self {
            obs_dim: learner.input_features.dim(&observation),
            observation: Some(observation),
            features: learner.input_features,
            action_dim: crate::robot::ACTION_DIM,
            hidden,
            batch_norm,
            bn_eps,
            log_std_min: learner.log_std_min as f32,
            log_std_max: learner.log_std_max as f32,
        }
    }
}

/// The `bn_eps` of a network without normalisation: unused by inference, but part of the layout's hash.
pub const UNUSED_BN_EPS: f32 = 1e-3;

/// Where one tensor sits in the flat parameter vector.
#[derive(Clone, Debug, PartialEq)]
pub struct TensorSpec {
    pub name: String,
    pub shape: Vec<usize>,
    pub offset: usize,
}

impl TensorSpec {
    pub fn len(&self) -> usize {
        self.shape.iter().product()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// The flat layout of a policy's parameters, with a hash that changes whenever any name, shape, offset or
/// inference constant changes.
#[derive(Clone, Debug, PartialEq)]
pub struct PolicyLayout {
    pub arch: PolicyArch,
    pub tensors: Vec<TensorSpec>,
    /// Total number of `f32` values.
    pub len: usize,
    pub hash: u64,
}

/// Why inference refused to run.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum PolicyError {
    #[error("parameter vector has {got} values, the layout (hash {hash:#018x}) needs {expected}")]
    ParamsLength {
        got: usize,
        expected: usize,
        hash: u64,
    },
    #[error("layout hash {got:#018x} does not match the expected {expected:#018x}")]
    LayoutMismatch { got: u64, expected: u64 },
    #[error("`{what}` has {got} values, expected {expected} ({rows} rows)")]
    Shape {
        what: &'static str,
        got: usize,
        expected: usize,
        rows: usize,
    },
    #[error("observation value {value} at index {index} is not finite")]
    NonFiniteObs { index: usize, value: f32 },
    #[error("parameter `{name}` holds a non-finite value {value}")]
    NonFiniteParam { name: String, value: f32 },
    #[error("invalid architecture: {0}")]
    Arch(String),
}

impl PolicyLayout {
    pub fn new(arch: PolicyArch) -> Result<Self, PolicyError> {
        if arch.obs_dim == 0
            || arch.action_dim == 0
            || arch.hidden.is_empty()
            || arch.hidden.contains(&0)
        {
            return Err(PolicyError::Arch(format!(
                "obs_dim {}, action_dim {}, hidden {:?}: all must be non-zero and hidden non-empty",
                arch.obs_dim, arch.action_dim, arch.hidden
            )));
        }
        match &arch.observation {
            Some(layout) if arch.obs_dim != arch.features.dim(layout) => {
                return Err(PolicyError::Arch(format!(
                    "obs_dim {} does not match the {} input features of the observation {}, which have {} values",
                    arch.obs_dim,
                    arch.features.name(),
                    layout.describe(),
                    arch.features.dim(layout)
                )));
            }
            None if arch.features != InputFeatures::Raw => {
                return Err(PolicyError::Arch(format!(
                    "the {} input features need the observation's layout",
                    arch.features.name()
                )));
            }
            _ => {}
        }
        let input_dim = arch.obs_dim;
        // Written so that NaN fails every check.
        let ordered = |a: f32, b: f32| a.partial_cmp(&b) == Some(std::cmp::Ordering::Less);
        if !ordered(0.0, arch.bn_eps) || !ordered(arch.log_std_min, arch.log_std_max) {
            return Err(PolicyError::Arch(format!(
                "bn_eps {} must be > 0 and log_std_min {} < log_std_max {}",
                arch.bn_eps, arch.log_std_min, arch.log_std_max
            )));
        }
        let mut tensors = Vec::new();
        let mut offset = 0;
        let mut push = |name: String, shape: Vec<usize>| {
            let spec = TensorSpec {
                name,
                shape,
                offset,
            };
            offset += spec.len();
            tensors.push(spec);
        };
        let push_bn = |push: &mut dyn FnMut(String, Vec<usize>), k: usize, width: usize| {
            for part in ["scale", "bias", "mean", "var"] {
                push(format!("bn{k}.{part}"), vec![width]);
            }
        };
        if arch.batch_norm {
            push_bn(&mut push, 0, input_dim);
        }
        let mut fan_in = input_dim;
        for (i, &width) in arch.hidden.iter().enumerate() {
            let k = i + 1;
            push(format!("fc{k}.weight"), vec![fan_in, width]);
            push(format!("fc{k}.bias"), vec![width]);
            if arch.batch_norm {
                push_bn(&mut push, k, width);
            }
            fan_in = width;
        }
        push("head.weight".into(), vec![fan_in, 2 * arch.action_dim]);
        push("head.bias".into(), vec![2 * arch.action_dim]);
        let len = offset;

        let mut canonical = String::from("maneuvernet-policy-v1;");
        for t in &tensors {
            canonical.push_str(&format!("{}:{:?}@{};", t.name, t.shape, t.offset));
        }
        canonical.push_str(&format!(
            "eps={:08x};log_std=[{:08x},{:08x}]",
            arch.bn_eps.to_bits(),
            arch.log_std_min.to_bits(),
            arch.log_std_max.to_bits()
        ));
        if arch.features != InputFeatures::Raw {
            // Appended only when not raw, so the hashes of existing raw policies stay what they were.
            canonical.push_str(&format!(";features={}", arch.features.name()));
        }
        if let Some(layout) = arch.observation.as_ref().filter(|l| !l.is_paper()) {
            // Appended only for other layouts, so the hashes of the paper's policies stay what they were.
            canonical.push_str(&format!(";observation={}", layout.describe()));
        }
        let hash = fnv1a64(canonical.as_bytes());
        Ok(Self {
            arch,
            tensors,
            len,
            hash,
        })
    }

    /// Values per row that [`Policy::forward`] takes: the observation's length (before the features).
    pub fn input_len(&self) -> usize {
        self.arch
            .observation
            .as_ref()
            .map_or(self.arch.obs_dim, ObservationLayout::len)
    }

    pub fn tensor(&self, name: &str) -> Option<&TensorSpec> {
        self.tensors.iter().find(|t| t.name == name)
    }

    /// The slice of `params` holding tensor `name`; panics on an unknown name (a programming error).
    pub fn slice<'a>(&self, params: &'a [f32], name: &str) -> &'a [f32] {
        let t = self
            .tensor(name)
            .unwrap_or_else(|| panic!("policy layout has no tensor `{name}`"));
        &params[t.offset..t.offset + t.len()]
    }

    pub fn slice_mut<'a>(&self, params: &'a mut [f32], name: &str) -> &'a mut [f32] {
        let t = self
            .tensor(name)
            .unwrap_or_else(|| panic!("policy layout has no tensor `{name}`"));
        &mut params[t.offset..t.offset + t.len()]
    }

    /// Checks a received vector before use: its length and that every value is finite.
    pub fn check_params(&self, params: &[f32]) -> Result<(), PolicyError> {
        if params.len() != self.len {
            return Err(PolicyError::ParamsLength {
                got: params.len(),
                expected: self.len,
                hash: self.hash,
            });
        }
        for t in &self.tensors {
            if let Some(&value) = params[t.offset..t.offset + t.len()]
                .iter()
                .find(|v| !v.is_finite())
            {
                return Err(PolicyError::NonFiniteParam {
                    name: t.name.clone(),
                    value,
                });
            }
        }
        Ok(())
    }
}

/// FNV-1a, 64 bits: a stable hash (the same in every process and build) of a short canonical text.
pub fn fnv1a64(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

/// Fills `out` with independent standard normal samples (Box-Muller in f64), the noise of the stochastic
/// policy. The learner uses the same function, so both sides draw the same numbers from the same RNG state.
pub fn fill_standard_normal<R: Rng + ?Sized>(rng: &mut R, out: &mut [f32]) {
    let mut chunks = out.chunks_exact_mut(2);
    for pair in &mut chunks {
        let (a, b) = box_muller(rng);
        pair[0] = a as f32;
        pair[1] = b as f32;
    }
    if let [last] = chunks.into_remainder() {
        *last = box_muller(rng).0 as f32;
    }
}

fn box_muller<R: Rng + ?Sized>(rng: &mut R) -> (f64, f64) {
    // 53 random bits in (0, 1]: never 0, so ln is finite.
    let u1 = ((rng.next_u64() >> 11) + 1) as f64 * (1.0 / (1u64 << 53) as f64);
    let u2 = (rng.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64);
    let radius = (-2.0 * u1.ln()).sqrt();
    let angle = std::f64::consts::TAU * u2;
    (radius * angle.cos(), radius * angle.sin())
}

/// Runs the policy's forward pass for a batch of observations; owns its scratch buffers and the tensor
/// offsets resolved once, so inference allocates nothing.
pub struct Policy {
    layout: PolicyLayout,
    rows_capacity: usize,
    buf_a: Vec<f32>,
    buf_b: Vec<f32>,
    head: Vec<f32>,
    bn_mul: Vec<f32>,
    /// Per normalisation layer k (index k): the ranges of scale, bias, mean, var.
    bn: Vec<[std::ops::Range<usize>; 4]>,
    /// Per dense layer (the head last): the ranges of weight and bias.
    dense: Vec<[std::ops::Range<usize>; 2]>,
}

impl Policy {
    pub fn new(layout: PolicyLayout, rows_capacity: usize) -> Self {
        let widest = layout
            .arch
            .hidden
            .iter()
            .copied()
            .chain([layout.arch.obs_dim])
            .max()
            .unwrap_or(0);
        let head = 2 * layout.arch.action_dim;
        let range = |name: &str| {
            let t = layout
                .tensor(name)
                .unwrap_or_else(|| panic!("policy layout has no tensor `{name}`"));
            t.offset..t.offset + t.len()
        };
        let n_hidden = layout.arch.hidden.len();
        let bn = if layout.arch.batch_norm {
            (0..=n_hidden)
                .map(|k| ["scale", "bias", "mean", "var"].map(|p| range(&format!("bn{k}.{p}"))))
                .collect()
        } else {
            Vec::new()
        };
        let mut dense: Vec<[std::ops::Range<usize>; 2]> = (1..=n_hidden)
            .map(|k| {
                [
                    range(&format!("fc{k}.weight")),
                    range(&format!("fc{k}.bias")),
                ]
            })
            .collect();
        dense.push([range("head.weight"), range("head.bias")]);
        Self {
            rows_capacity,
            buf_a: vec![0.0; rows_capacity * widest],
            buf_b: vec![0.0; rows_capacity * widest],
            head: vec![0.0; rows_capacity * head],
            bn_mul: vec![0.0; widest],
            bn,
            dense,
            layout,
        }
    }

    pub fn layout(&self) -> &PolicyLayout {
        &self.layout
    }

    /// The head's output for `rows` observations: per row the mean (action_dim values) then the clipped log_std.
    pub fn forward(
        &mut self,
        params: &[f32],
        obs: &[f32],
        rows: usize,
    ) -> Result<&[f32], PolicyError> {
        let arch = &self.layout.arch;
        if params.len() != self.layout.len {
            return Err(PolicyError::ParamsLength {
                got: params.len(),
                expected: self.layout.len,
                hash: self.layout.hash,
            });
        }
        let input_len = self.layout.input_len();
        if obs.len() != rows * input_len || rows > self.rows_capacity {
            return Err(PolicyError::Shape {
                what: "obs",
                got: obs.len(),
                expected: rows * input_len,
                rows,
            });
        }
        if let Some((index, &value)) = obs.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(PolicyError::NonFiniteObs { index, value });
        }
        let (a, b) = (&mut self.buf_a, &mut self.buf_b);
        let mut width = arch.obs_dim;
        match &arch.observation {
            Some(layout) => arch.features.rows(layout, obs, &mut a[..rows * width]),
            None => a[..rows * width].copy_from_slice(obs),
        }
        if arch.batch_norm {
            let mul = &mut self.bn_mul[..width];
            eval_batch_renorm(
                &self.bn[0],
                params,
                &mut a[..rows * width],
                mul,
                arch.bn_eps,
            );
        }
        for (i, &out_w) in arch.hidden.iter().enumerate() {
            let [w_range, b_range] = &self.dense[i];
            dense(
                &a[..rows * width],
                &params[w_range.clone()],
                &params[b_range.clone()],
                &mut b[..rows * out_w],
                width,
                out_w,
                true,
            );
            width = out_w;
            if arch.batch_norm {
                let mul = &mut self.bn_mul[..width];
                eval_batch_renorm(
                    &self.bn[i + 1],
                    params,
                    &mut b[..rows * width],
                    mul,
                    arch.bn_eps,
                );
            }
            std::mem::swap(a, b);
        }
        let head_w = 2 * arch.action_dim;
        let head = &mut self.head[..rows * head_w];
        let [w_range, b_range] = &self.dense[arch.hidden.len()];
        dense(
            &a[..rows * width],
            &params[w_range.clone()],
            &params[b_range.clone()],
            head,
            width,
            head_w,
            false,
        );
        for row in head.chunks_exact_mut(head_w) {
            for log_std in &mut row[arch.action_dim..] {
                *log_std = log_std.clamp(arch.log_std_min, arch.log_std_max);
            }
        }
        Ok(&self.head[..rows * head_w])
    }

    /// Actions for `rows` observations into `out` (`rows * action_dim`): tanh(mean) when `noise` is `None`,
    /// otherwise tanh(mean + exp(log_std) * noise) with `noise` standard normal, `rows * action_dim` values.
    pub fn act(
        &mut self,
        params: &[f32],
        obs: &[f32],
        rows: usize,
        noise: Option<&[f32]>,
        out: &mut [f32],
    ) -> Result<(), PolicyError> {
        let act_dim = self.layout.arch.action_dim;
        if out.len() != rows * act_dim {
            return Err(PolicyError::Shape {
                what: "out",
                got: out.len(),
                expected: rows * act_dim,
                rows,
            });
        }
        if let Some(noise) = noise
            && noise.len() != rows * act_dim
        {
            return Err(PolicyError::Shape {
                what: "noise",
                got: noise.len(),
                expected: rows * act_dim,
                rows,
            });
        }
        let head = self.forward(params, obs, rows)?;
        for r in 0..rows {
            let row = &head[r * 2 * act_dim..(r + 1) * 2 * act_dim];
            for j in 0..act_dim {
                let u = match noise {
                    None => row[j],
                    Some(noise) => row[j] + row[act_dim + j].exp() * noise[r * act_dim + j],
                };
                out[r * act_dim + j] = u.tanh();
            }
        }
        Ok(())
    }
}

/// y = (x - running_mean) / sqrt(running_var + eps) * scale + bias, in place; `mul` is scratch of the width.
fn eval_batch_renorm(
    ranges: &[std::ops::Range<usize>; 4],
    params: &[f32],
    x: &mut [f32],
    mul: &mut [f32],
    eps: f32,
) {
    let [scale, bias, mean, var] = ranges.clone().map(|r| &params[r]);
    let width = mul.len();
    for j in 0..width {
        mul[j] = scale[j] / (var[j] + eps).sqrt();
    }
    for row in x.chunks_exact_mut(width) {
        for j in 0..width {
            row[j] = (row[j] - mean[j]) * mul[j] + bias[j];
        }
    }
}

/// out = x W + b (optionally followed by ReLU) for row-major `x` `[rows, fan_in]` and `W` `[fan_in, fan_out]`.
fn dense(
    x: &[f32],
    w: &[f32],
    b: &[f32],
    out: &mut [f32],
    fan_in: usize,
    fan_out: usize,
    relu: bool,
) {
    pulp::Arch::new().dispatch(
        #[inline(always)]
        || {
            for (x_row, out_row) in x.chunks_exact(fan_in).zip(out.chunks_exact_mut(fan_out)) {
                out_row.copy_from_slice(b);
                for (&xi, w_row) in x_row.iter().zip(w.chunks_exact(fan_out)) {
                    for (o, &wv) in out_row.iter_mut().zip(w_row) {
                        *o += xi * wv;
                    }
                }
                if relu {
                    for o in out_row.iter_mut() {
                        *o = o.max(0.0);
                    }
                }
            }
        },
    );
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn arch(batch_norm: bool) -> PolicyArch {
        PolicyArch {
            obs_dim: 3,
            observation: None,
            features: crate::features::InputFeatures::Raw,
            action_dim: 2,
            hidden: vec![4, 5],
            batch_norm,
            bn_eps: 1e-3,
            log_std_min: -20.0,
            log_std_max: 2.0,
        }
    }

    #[test]
    fn layout_offsets_are_contiguous_and_hash_tracks_shape() {
        let l = PolicyLayout::new(arch(true)).unwrap();
        let mut expected_offset = 0;
        for t in &l.tensors {
            assert_eq!(t.offset, expected_offset, "{}", t.name);
            expected_offset += t.len();
        }
        assert_eq!(l.len, expected_offset);
        assert_eq!(l.tensor("fc2.weight").unwrap().shape, vec![4, 5]);
        let no_bn = PolicyLayout::new(arch(false)).unwrap();
        assert_ne!(l.hash, no_bn.hash);
        assert!(no_bn.tensor("bn0.mean").is_none());
        let mut wider = arch(true);
        wider.hidden = vec![4, 6];
        assert_ne!(PolicyLayout::new(wider).unwrap().hash, l.hash);
        // Naming the paper's layout keeps the hash; another layout changes it; a width it does not fit is refused.
        let mut paper = arch(true);
        paper.obs_dim = 14;
        let bare = PolicyLayout::new(paper.clone()).unwrap().hash;
        paper.observation = Some(ObservationLayout::paper());
        assert_eq!(PolicyLayout::new(paper.clone()).unwrap().hash, bare);
        use crate::observation::ObsField::*;
        let small = ObservationLayout::from_fields(vec![RobotPosition, GoalPosition, Yaw]).unwrap();
        paper.observation = Some(small.clone());
        assert!(PolicyLayout::new(paper.clone()).is_err());
        paper.obs_dim = 5;
        assert_ne!(PolicyLayout::new(paper).unwrap().hash, bare);
    }

    #[test]
    fn forward_matches_a_hand_computation_without_normalisation() {
        let mut a = arch(false);
        a.hidden = vec![2];
        a.obs_dim = 2;
        a.action_dim = 1;
        let l = PolicyLayout::new(a).unwrap();
        let mut p = vec![0.0; l.len];
        l.slice_mut(&mut p, "fc1.weight")
            .copy_from_slice(&[1.0, -1.0, 2.0, 0.5]);
        l.slice_mut(&mut p, "fc1.bias")
            .copy_from_slice(&[0.1, -0.2]);
        l.slice_mut(&mut p, "head.weight")
            .copy_from_slice(&[0.5, 10.0, -1.0, 0.0]);
        l.slice_mut(&mut p, "head.bias")
            .copy_from_slice(&[0.2, 0.0]);
        let mut policy = Policy::new(l, 1);
        // h = relu([1*1 + 2*2 + 0.1, -1 + 0.5*2 - 0.2]) = [5.1, 0]; mean = 0.5*5.1 + 0.2; log_std = 51 -> clip 2.
        let head = policy.forward(&p, &[1.0, 2.0], 1).unwrap().to_vec();
        assert!((head[0] - 2.75).abs() < 1e-6, "{head:?}");
        assert_eq!(head[1], 2.0);
        let mut out = [0.0];
        policy.act(&p, &[1.0, 2.0], 1, None, &mut out).unwrap();
        assert!((out[0] - 2.75f32.tanh()).abs() < 1e-6);
        policy
            .act(&p, &[1.0, 2.0], 1, Some(&[-0.5]), &mut out)
            .unwrap();
        assert!((out[0] - (2.75 - 0.5 * 2f32.exp()).tanh()).abs() < 1e-6);
    }

    #[test]
    fn bad_inputs_are_refused_by_name() {
        let l = PolicyLayout::new(arch(true)).unwrap();
        let p = vec![0.0; l.len];
        let mut policy = Policy::new(l.clone(), 2);
        assert!(matches!(
            policy.forward(&p[1..], &[0.0; 3], 1),
            Err(PolicyError::ParamsLength { .. })
        ));
        assert!(matches!(
            policy.forward(&p, &[0.0; 4], 1),
            Err(PolicyError::Shape { what: "obs", .. })
        ));
        assert!(matches!(
            policy.forward(&p, &[0.0, f32::NAN, 0.0], 1),
            Err(PolicyError::NonFiniteObs { index: 1, .. })
        ));
        let mut bad = p.clone();
        bad[l.tensor("fc1.bias").unwrap().offset] = f32::INFINITY;
        assert!(
            matches!(l.check_params(&bad), Err(PolicyError::NonFiniteParam { ref name, .. }) if name == "fc1.bias")
        );
    }

    #[test]
    fn standard_normal_has_unit_moments() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let mut v = vec![0.0f32; 20001];
        fill_standard_normal(&mut rng, &mut v);
        let n = v.len() as f64;
        let mean = v.iter().map(|&x| x as f64).sum::<f64>() / n;
        let var = v.iter().map(|&x| (x as f64 - mean).powi(2)).sum::<f64>() / n;
        assert!(
            mean.abs() < 0.03 && (var - 1.0).abs() < 0.05,
            "mean {mean} var {var}"
        );
    }
}
