//! How far the learner lets the simulators run ahead of its updates, and what it owes them: the rules of
//! budgets, owed updates and weights versions, apart from the ports they are sent on, so the driver's stages
//! only ask "is it due?" and send.

use shared::config::{Algo, Config, TimingMode};

use super::feeds::SimFeeds;

pub struct Pacing {
    pub lockstep: bool,
    num_envs: u64,
    learning_starts: u64,
    /// Gradient steps one pool step earns once learning started (`learner.utd` per env).
    updates_per_pool_step: u64,
    /// Pool steps a free-running simulator may be ahead of the trained ones.
    lead: u64,
    policy_delay: u64,
    /// Pool steps of random actions (before the first weights).
    pub random_pool_steps: u64,
    pub total_pool_steps: u64,
    /// Updates owed and not yet done (free-running).
    pub owed: u64,
    pub published_version: u64,
    /// Header sequence number of the next control record.
    pub control_seq: u64,
}

impl Pacing {
    pub fn new(config: &Config) -> Self {
        let l = &config.learner;
        let num_envs = config.pipeline.num_envs as u64;
        let policy_delay = match l.algo {
            Algo::CrossQ => l.crossq.policy_delay,
            Algo::Sac => l.sac.policy_delay,
        }
        .max(1);
        Self {
            lockstep: config.pipeline.timing == TimingMode::Lockstep,
            num_envs,
            learning_starts: l.learning_starts,
            updates_per_pool_step: u64::from(l.utd) * num_envs,
            lead: (config.pipeline.max_lead_steps / num_envs).max(1),
            policy_delay: u64::from(policy_delay),
            random_pool_steps: l.learning_starts.div_ceil(num_envs),
            total_pool_steps: l.total_steps.div_ceil(num_envs),
            owed: 0,
            published_version: 0,
            control_seq: 0,
        }
    }

    /// Updates owed once `feeds.received` pool steps are in (the in-process loop's rule, per pool step).
    pub fn updates_owed_now(&self, feeds: &SimFeeds, can_sample: bool) -> u64 {
        if feeds.received * self.num_envs > self.learning_starts && can_sample {
            self.updates_per_pool_step
        } else {
            0
        }
    }

    /// Free-running: updates owed are worked off one at a time, looking for new transitions between two.
    pub fn owes_free_running_updates(&self) -> bool {
        !self.lockstep && self.owed > 0
    }

    /// Free-running, after an update: the first weights at once, then every `policy_delay` updates and when no
    /// update is owed any more. `n_updates` counts the update just done.
    pub fn free_running_weights_due(&self, n_updates: u64) -> bool {
        let since = n_updates + 1 - self.published_version;
        self.published_version == 0 || since >= self.policy_delay || self.owed == 0
    }

    /// Lockstep: the actor needs its first weights before the first step that is not random.
    pub fn lockstep_needs_first_weights(&self, feeds: &SimFeeds) -> bool {
        self.lockstep && feeds.received >= self.random_pool_steps && self.published_version == 0
    }

    pub fn run_complete(&self, feeds: &SimFeeds) -> bool {
        feeds.received >= self.total_pool_steps && self.owed == 0
    }

    /// The budgets the timing mode allows now, put into `feeds` when they grew; true when they are to be sent.
    pub fn grant(&self, feeds: &mut SimFeeds) -> bool {
        let budgets = if self.lockstep {
            // One sim (the config refuses more in lockstep).
            let budget = if feeds.received < self.random_pool_steps {
                self.random_pool_steps
            } else {
                feeds.received + 1
            };
            vec![budget.min(self.total_pool_steps)]
        } else {
            match self.free_running_budgets(feeds) {
                Some(budgets) => budgets,
                None => return false,
            }
        };
        let grew = budgets
            .iter()
            .zip(&feeds.sims)
            .any(|(b, f)| *b > f.last_budget);
        if !(grew || self.control_seq == 0) {
            return false;
        }
        for (feed, budget) in feeds.sims.iter_mut().zip(budgets) {
            feed.last_budget = feed.last_budget.max(budget);
        }
        true
    }

    /// The trained pool steps plus the lead, shared among the sims; None when too little changed to send.
    fn free_running_budgets(&self, feeds: &SimFeeds) -> Option<Vec<u64>> {
        let untrained = self.owed.div_ceil(self.updates_per_pool_step.max(1));
        let trained = feeds.received - untrained;
        let limit = (trained + self.lead)
            .max(self.random_pool_steps)
            .min(self.total_pool_steps);
        let sims = feeds.sims.len() as u64;
        let share = limit.saturating_sub(feeds.received).div_ceil(sims);
        let budgets: Vec<u64> = feeds
            .sims
            .iter()
            .map(|f| (f.received + share).max(f.last_budget))
            .collect();
        // Small increments are batched: a simulator is far from its limit when it moves by little.
        let step = (self.lead / sims / 8).max(1);
        let worth_sending = self.control_seq == 0
            || limit >= self.total_pool_steps
            || budgets
                .iter()
                .zip(&feeds.sims)
                .any(|(b, f)| *b >= f.last_budget + step);
        worth_sending.then_some(budgets)
    }
}
