//! An ensemble of Q networks `Q_k(s, a)` fed with the concatenation `[s, a]`, as SBX's `VectorCritic`:
//! independent parameters and normalisation statistics per member, the same input rows for all.
//!
//! Members share nothing during a pass, so with `parallel` each runs on its own core with single-threaded
//! matrix products: every kernel of the step (products, normalisation, optimiser) is then split over the
//! cores with no synchronisation inside a pass, where threading each product leaves the element-wise work
//! serial and pays a fork-join per product.

use rand::Rng;

use super::Mode;
use super::batch_renorm::BatchRenormConfig;
use super::matmul::MatMulConfig;
use super::mlp::{Mlp, MlpConfig};
use super::profile::Phase;
use super::state::StateVisitor;

#[derive(Clone, Debug, PartialEq)]
pub struct CriticConfig {
    pub obs_dim: usize,
    pub action_dim: usize,
    pub hidden: Vec<usize>,
    pub n_critics: usize,
    pub batch_norm: Option<BatchRenormConfig>,
    pub max_rows: usize,
    /// One member per core (see the module doc) instead of threaded products.
    pub parallel: bool,
}

pub struct Critics {
    pub cfg: CriticConfig,
    pub nets: Vec<Mlp>,
}

impl Critics {
    pub fn new<R: Rng + ?Sized>(cfg: CriticConfig, mm: MatMulConfig, rng: &mut R) -> Self {
        let mm = if cfg.parallel {
            MatMulConfig { threads: 1, ..mm }
        } else {
            mm
        };
        let nets = (0..cfg.n_critics)
            .map(|_| {
                Mlp::new(
                    MlpConfig {
                        input: cfg.obs_dim + cfg.action_dim,
                        hidden: cfg.hidden.clone(),
                        output: 1,
                        batch_norm: cfg.batch_norm,
                        max_rows: cfg.max_rows,
                    },
                    mm,
                    Phase::CriticGemm,
                    rng,
                )
            })
            .collect();
        Self { cfg, nets }
    }

    /// Forward pass of every member over the rows of `parts` stacked in order: each part is
    /// `(observations [n, obs_dim], actions [n, action_dim])`. Read the values with [`Critics::q`].
    pub fn forward(&mut self, parts: &[(&[f32], &[f32])], mode: Mode) -> usize {
        let (od, ad) = (self.cfg.obs_dim, self.cfg.action_dim);
        let rows: usize = parts.iter().map(|(o, _)| o.len() / od).sum();
        let (first, rest) = self.nets.split_first_mut().expect("at least one critic");
        let input = first.input_mut(rows);
        let mut r0 = 0;
        for (obs, act) in parts {
            let n = obs.len() / od;
            assert_eq!(
                act.len(),
                n * ad,
                "critic input: {} actions for {n} observations",
                act.len()
            );
            for r in 0..n {
                let row = &mut input[(r0 + r) * (od + ad)..(r0 + r + 1) * (od + ad)];
                row[..od].copy_from_slice(&obs[r * od..(r + 1) * od]);
                row[od..].copy_from_slice(&act[r * ad..(r + 1) * ad]);
            }
            r0 += n;
        }
        for net in rest.iter_mut() {
            net.input_mut(rows).copy_from_slice(input);
        }
        self.for_each_member(|_, net| {
            net.forward(rows, mode);
        });
        rows
    }

    /// Runs `f(k, member_k)` for every member, one per core when `parallel`.
    pub fn for_each_member(&mut self, f: impl Fn(usize, &mut Mlp) + Sync) {
        if self.cfg.parallel {
            use rayon::prelude::*;
            self.nets
                .par_iter_mut()
                .enumerate()
                .for_each(|(k, net)| f(k, net));
        } else {
            self.nets
                .iter_mut()
                .enumerate()
                .for_each(|(k, net)| f(k, net));
        }
    }

    /// Runs `f(k, member_k, item_k)` for every member with its own item (a gradient buffer, a loss slot).
    pub fn for_each_member_with<T: Send>(
        &mut self,
        items: &mut [T],
        f: impl Fn(usize, &mut Mlp, &mut T) + Sync,
    ) {
        assert_eq!(items.len(), self.nets.len(), "one item per critic");
        if self.cfg.parallel {
            use rayon::prelude::*;
            self.nets
                .par_iter_mut()
                .zip(items.par_iter_mut())
                .enumerate()
                .for_each(|(k, (net, it))| f(k, net, it));
        } else {
            self.nets
                .iter_mut()
                .zip(items.iter_mut())
                .enumerate()
                .for_each(|(k, (net, it))| f(k, net, it));
        }
    }

    /// Q values of member `k` from the last forward pass, one per row.
    pub fn q(&self, k: usize) -> &[f32] {
        self.nets[k].output()
    }

    /// `dL/daction` of member `k` at row `r` after a backward pass with `input_grad`.
    pub fn action_grad(&self, k: usize, r: usize) -> &[f32] {
        let (od, ad) = (self.cfg.obs_dim, self.cfg.action_dim);
        &self.nets[k].input_grad()[r * (od + ad) + od..(r + 1) * (od + ad)]
    }

    pub fn visit(&mut self, prefix: &str, v: &mut dyn StateVisitor) {
        for (k, net) in self.nets.iter_mut().enumerate() {
            net.visit(&format!("{prefix}{k}."), "out", v);
        }
    }

    /// `self = tau * source + (1 - tau) * self`, member by member.
    pub fn polyak_from(&mut self, source: &Critics, tau: f32) {
        for (d, s) in self.nets.iter_mut().zip(&source.nets) {
            d.polyak_from(s, tau);
        }
    }
}
