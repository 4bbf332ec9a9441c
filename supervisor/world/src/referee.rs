//! The referee: the checks that end a run and the summary, fed tick by tick. The in-process
//! engine and the multi-process supervisor both drive one, in the same order, on the same
//! messages, so their summaries (and trajectory hashes) agree bit for bit.

use crate::diagnostics::Diagnostics;
use crate::outcome::{Outcome, check_commands, check_world, min_obstacle_clearance};
use crate::summary::{RunSummary, SummaryBuilder};
use crate::tick::TickRecord;
use lasso_core::messages::{AgentState, Command, Estimate, Phase, TargetTruth};
use lasso_core::scenario::{Scenario, SensingMode};
use std::time::Instant;

/// Judges a run from its messages.
#[derive(Debug, Clone)]
pub struct Referee {
    dt_s: f64,
    max_steps: u64,
    reach_m: f64,
    min_separation_m: f64,
    lambda: Vec<f64>,
    base_lambda: Vec<f64>,
    obstacles: Vec<lasso_core::obstacle::Obstacle>,
    /// The smallest clearance to an obstacle so far, m (SPEC §13); None without obstacles.
    min_clearance_m: Option<f64>,
    summary: SummaryBuilder,
    /// The previous tick's chain lengths, handed back to [`Diagnostics::of_reusing`] so a
    /// tick allocates nothing.
    spare_chain: Vec<f64>,
    started: Instant,
}

impl Referee {
    /// A referee for `scenario` (validated); its wall clock starts now.
    pub fn new(scenario: &Scenario) -> Referee {
        let sensing = match scenario.sensing.mode {
            SensingMode::Perfect => "perfect",
            SensingMode::Lidar => "lidar",
        };
        Referee {
            dt_s: scenario.scenario.dt_s,
            max_steps: scenario.max_steps(),
            reach_m: scenario.guidance.reach_m,
            min_separation_m: scenario.limits.min_separation_m,
            lambda: scenario.lambda_weights(),
            base_lambda: scenario.lambda_weights(),
            obstacles: scenario.obstacles(),
            min_clearance_m: None,
            summary: SummaryBuilder::new(
                &scenario.scenario.name,
                scenario.scenario.seed,
                scenario.n_agents(),
                sensing,
            ),
            spare_chain: Vec::with_capacity(scenario.n_agents().saturating_sub(1)),
            started: Instant::now(),
        }
    }

    /// Degrade mode: from now on the world is the agents `ids` (chain order); the
    /// diagnostics weigh them with λ renormalised over them, as fusion does.
    pub fn set_formation(&mut self, ids: &[u32]) {
        self.lambda = lasso_core::kinematics::weights_of(&self.base_lambda, ids);
    }

    /// The world at tick k, before fusion acts on it: contact, collision, divergence of a
    /// state, or the end of `t_max_s`.
    pub fn before_tick(&self, tick: u64, states: &[AgentState], truth: &TargetTruth) -> Option<Outcome> {
        check_world(
            states,
            truth,
            self.reach_m,
            self.min_separation_m,
            &self.obstacles,
            tick as f64 * self.dt_s,
        )
        .or_else(|| (tick >= self.max_steps).then_some(Outcome::Timeout))
    }

    /// Tick k as it happened (`tracks`: fusion's obstacle tracks, where known); `observe`
    /// sees its record. Returns the outcome if the commands
    /// themselves diverged.
    #[allow(clippy::too_many_arguments)]
    pub fn tick(
        &mut self,
        tick: u64,
        states: &[AgentState],
        truth: &TargetTruth,
        commands: &[Command],
        next_states: &[AgentState],
        estimate: Option<&Estimate>,
        tracks: &[lasso_core::obstacle::TrackSnapshot],
        observe: &mut dyn FnMut(&TickRecord<'_>),
    ) -> Option<Outcome> {
        let phase = commands.first().and_then(|c| Phase::from_wire(c.phase)).unwrap_or(Phase::Caging);
        let chain = std::mem::take(&mut self.spare_chain);
        let diag = Diagnostics::of_reusing(states, truth, &self.lambda, chain);
        let rec = TickRecord {
            nees: crate::tick::nees_of(estimate, &diag),
            tick,
            t_s: tick as f64 * self.dt_s,
            phase,
            states,
            truth,
            commands,
            next_states,
            estimate,
            tracks,
            diag,
        };
        self.summary.add(&rec);
        self.note_clearance(states, rec.t_s);
        observe(&rec);
        self.spare_chain = rec.diag.chain_m;
        check_commands(states, commands)
    }

    /// The summary of a run that ended with `outcome` at tick `tick` in world `states`,
    /// `truth`.
    pub fn finish(
        mut self,
        outcome: &Outcome,
        tick: u64,
        states: &[AgentState],
        truth: &TargetTruth,
    ) -> RunSummary {
        self.note_clearance(states, tick as f64 * self.dt_s);
        self.summary.finish_world(Diagnostics::of(states, truth, &self.lambda), states, truth);
        let mut s =
            self.summary.build(outcome, tick as f64 * self.dt_s, self.started.elapsed().as_secs_f64());
        s.min_obstacle_clearance_m = self.min_clearance_m;
        s
    }

    fn note_clearance(&mut self, states: &[AgentState], t_s: f64) {
        if let Some(c) = min_obstacle_clearance(states, &self.obstacles, t_s) {
            self.min_clearance_m = Some(self.min_clearance_m.map_or(c, |m| m.min(c)));
        }
    }
}
