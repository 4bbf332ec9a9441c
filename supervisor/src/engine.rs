//! The in-process engine: the agent, target and fusion step functions wired with plain
//! calls, one tick at a time, exchanging the same wire messages the processes do.

use crate::diagnostics::Diagnostics;
use crate::outcome::{Outcome, check_commands, check_world};
use crate::summary::{RunSummary, SummaryBuilder};
use lasso_agent::AgentLimits;
use lasso_agent::lidar::LidarConfig;
use lasso_core::messages::{AgentState, Command, Estimate, LidarScan, Phase, TargetTruth};
use lasso_core::scenario::{Scenario, SensingMode};
use lasso_fusion::{Fusion, FusionConfig, FusionInput};
use std::time::Instant;

/// One tick as it happened: the world at tick k, the commands fusion issued for it, and
/// the agents' states at k + 1 (which carry the controls actually applied).
#[derive(Debug, Clone)]
pub struct TickRecord<'a> {
    /// k.
    pub tick: u64,
    /// k · dt, s.
    pub t_s: f64,
    /// The guidance phase.
    pub phase: Phase,
    /// Agent states at k, id order.
    pub states: &'a [AgentState],
    /// Target truth at k.
    pub truth: &'a TargetTruth,
    /// Commands for the step k → k + 1, id order.
    pub commands: &'a [Command],
    /// Agent states at k + 1.
    pub next_states: &'a [AgentState],
    /// Fusion's estimate after tick k (lidar mode).
    pub estimate: Option<&'a Estimate>,
    /// Diagnostics of the world at k.
    pub diag: Diagnostics,
}

/// The in-process engine.
#[derive(Debug, Clone)]
pub struct Engine {
    scenario: Scenario,
    run_id: u64,
    fusion: Fusion,
    lambda: Vec<f64>,
    limits: AgentLimits,
    states: Vec<AgentState>,
    truth: TargetTruth,
    tick: u64,
    lidar: Option<LidarConfig>,
    scans: Vec<LidarScan>,
}

impl Engine {
    /// An engine at tick 0 of `scenario` (already validated).
    pub fn new(scenario: &Scenario, run_id: u64) -> Engine {
        let lidar = match scenario.sensing.mode {
            SensingMode::Perfect => None,
            // The scenario was validated, so the configuration is too; an invalid one would
            // give empty scans, which fusion counts as missed fixes.
            SensingMode::Lidar => lasso_agent::lidar_config(scenario).ok(),
        };
        let n = scenario.n_agents();
        let states = scenario
            .agents
            .iter()
            .enumerate()
            .map(|(i, a)| lasso_agent::initial_state((i + 1) as u32, a, run_id))
            .collect();
        Engine {
            fusion: Fusion::new(FusionConfig::from_scenario(scenario, run_id)),
            lambda: scenario.lambda_weights(),
            limits: AgentLimits::from(&scenario.limits),
            truth: lasso_target::initial_truth(&scenario.target, run_id),
            scenario: scenario.clone(),
            run_id,
            states,
            tick: 0,
            scans: if lidar.is_some() { vec![LidarScan::default(); n] } else { Vec::new() },
            lidar,
        }
    }

    /// Runs to the end, calling `observe` after every tick, and returns the summary.
    pub fn run(mut self, mut observe: impl FnMut(&TickRecord<'_>)) -> RunSummary {
        let started = Instant::now();
        let dt = self.scenario.scenario.dt_s;
        let max_steps = self.scenario.max_steps();
        let sensing = match self.scenario.sensing.mode {
            SensingMode::Perfect => "perfect",
            SensingMode::Lidar => "lidar",
        };
        let mut summary = SummaryBuilder::new(
            &self.scenario.scenario.name,
            self.scenario.scenario.seed,
            self.states.len(),
            sensing,
        );
        let outcome = loop {
            if let Some(o) = check_world(
                &self.states,
                &self.truth,
                self.scenario.guidance.reach_m,
                self.scenario.limits.min_separation_m,
            ) {
                break o;
            }
            if self.tick >= max_steps {
                break Outcome::Timeout;
            }
            let scanning =
                self.lidar.is_some() && self.tick.is_multiple_of(self.scenario.scan_period_ticks());
            if let (true, Some(cfg)) = (scanning, self.lidar.as_ref()) {
                for (s, out) in self.states.iter().zip(self.scans.iter_mut()) {
                    // An error leaves an empty scan, which fusion counts as a missed fix.
                    let _ = lasso_agent::scan_target(cfg, s, &self.truth, 0, out);
                }
            }
            let scan_refs: Vec<&LidarScan> = if scanning { self.scans.iter().collect() } else { Vec::new() };
            let input = FusionInput {
                tick: self.tick,
                states: &self.states,
                truth: &self.truth,
                scans: &scan_refs,
                stamp_ns: 0,
            };
            let out = match self.fusion.step(&input) {
                Ok(o) => o,
                Err(e) => break Outcome::Diverged { reason: format!("fusion: {e}") },
            };
            let next: Vec<AgentState> = self
                .states
                .iter()
                .zip(&out.commands)
                .map(|(s, c)| lasso_agent::step(s, c, dt, &self.limits, 0))
                .collect();
            let rec = TickRecord {
                tick: self.tick,
                t_s: self.tick as f64 * dt,
                phase: out.phase,
                states: &self.states,
                truth: &self.truth,
                commands: &out.commands,
                next_states: &next,
                estimate: out.estimate.as_ref(),
                diag: Diagnostics::of(&self.states, &self.truth, &self.lambda),
            };
            summary.add(&rec);
            observe(&rec);
            if let Some(o) = check_commands(&self.states, &out.commands) {
                break o;
            }
            self.truth = lasso_target::step(&self.truth, dt, 0);
            self.states = next;
            self.tick += 1;
        };
        summary.finish_world(
            Diagnostics::of(&self.states, &self.truth, &self.lambda),
            &self.states,
            &self.truth,
        );
        let _ = self.run_id;
        summary.build(&outcome, self.tick as f64 * dt, started.elapsed().as_secs_f64())
    }
}
