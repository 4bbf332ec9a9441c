//! The in-process engine: the agent, target and fusion step functions wired with plain
//! calls, one tick at a time, exchanging the same wire messages the processes do.

use crate::outcome::Outcome;
use crate::referee::Referee;
use crate::summary::RunSummary;
use crate::tick::TickRecord;
use lasso_agent::AgentLimits;
use lasso_agent::lidar::LidarConfig;
use lasso_core::messages::{AgentState, LidarScan, TargetTruth};
use lasso_core::scenario::{Scenario, SensingMode};
use lasso_fusion::{Fusion, FusionConfig, FusionInput, FusionOutput};

/// The in-process engine.
#[derive(Debug, Clone)]
pub struct Engine {
    scenario: Scenario,
    fusion: Fusion,
    limits: AgentLimits,
    states: Vec<AgentState>,
    truth: TargetTruth,
    tick: u64,
    lidar: Option<LidarConfig>,
    scans: Vec<LidarScan>,
    /// The scenario's obstacles (SPEC §13), which the lidar sees.
    obstacles: Vec<lasso_core::obstacle::Obstacle>,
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
            limits: AgentLimits::from(&scenario.limits),
            truth: lasso_target::initial_truth(&scenario.target, run_id),
            scenario: scenario.clone(),
            states,
            tick: 0,
            scans: if lidar.is_some() { vec![LidarScan::default(); n] } else { Vec::new() },
            lidar,
            obstacles: scenario.obstacles(),
        }
    }

    /// The summary of a run that ends with `outcome` before its first tick (one that could
    /// not start), describing the world at tick 0.
    pub fn summary_without_running(self, outcome: &Outcome) -> RunSummary {
        Referee::new(&self.scenario).finish(outcome, 0, &self.states, &self.truth)
    }

    /// Runs to the end, calling `observe` after every tick, and returns the summary.
    ///
    /// The tick's buffers (fusion's output, the next states) are reused from tick to tick.
    pub fn run(mut self, mut observe: impl FnMut(&TickRecord<'_>)) -> RunSummary {
        let dt = self.scenario.scenario.dt_s;
        let mut referee = Referee::new(&self.scenario);
        let mut out = FusionOutput::empty();
        let mut next: Vec<AgentState> = self.states.clone();
        let mut tracks: Vec<lasso_core::obstacle::TrackSnapshot> = Vec::new();
        // The scan references' buffer, empty between ticks (see `recycle`).
        let mut spare_refs: Vec<&'static LidarScan> = Vec::with_capacity(self.scans.len());
        let outcome = loop {
            if let Some(o) = referee.before_tick(self.tick, &self.states, &self.truth) {
                break o;
            }
            let scanning =
                self.lidar.is_some() && self.tick.is_multiple_of(self.scenario.scan_period_ticks());
            if let (true, Some(cfg)) = (scanning, self.lidar.as_ref()) {
                for (s, out) in self.states.iter().zip(self.scans.iter_mut()) {
                    // An error leaves an empty scan, which fusion counts as a missed fix.
                    let _ = lasso_agent::scan_target(cfg, s, &self.truth, &self.obstacles, dt, 0, out);
                }
            }
            let mut scan_refs = recycle(std::mem::take(&mut spare_refs));
            if scanning {
                scan_refs.extend(self.scans.iter());
            }
            let input = FusionInput {
                tick: self.tick,
                states: &self.states,
                truth: &self.truth,
                scans: &scan_refs,
                stamp_ns: 0,
            };
            let stepped = self.fusion.step_into(&input, &mut out);
            spare_refs = recycle(scan_refs);
            if let Err(e) = stepped {
                break Outcome::Diverged { reason: format!("fusion: {e}") };
            }
            tracks.clear();
            if self.lidar.is_some() {
                tracks.extend(self.fusion.estimator().tracks().tracks().iter().map(|t| t.snapshot()));
            }
            // Every agent has a command (fusion issues one per state, id order); each
            // state is written in place.
            next.truncate(out.commands.len().min(self.states.len()));
            for ((s, c), n) in self.states.iter().zip(&out.commands).zip(next.iter_mut()) {
                lasso_agent::kinematics::step_into(s, c, dt, &self.limits, 0, n);
            }
            let ended = referee.tick(
                self.tick,
                &self.states,
                &self.truth,
                &out.commands,
                &next,
                out.estimate.as_ref(),
                &tracks,
                &mut observe,
            );
            if let Some(o) = ended {
                break o;
            }
            self.truth = lasso_target::step(&self.truth, dt, 0);
            std::mem::swap(&mut self.states, &mut next);
            self.tick += 1;
        };
        referee.finish(&outcome, self.tick, &self.states, &self.truth)
    }
}

/// An empty vector of references with `v`'s allocation, for a new lifetime: the engine
/// keeps one buffer of scan references from tick to tick although each tick's references
/// borrow that tick's scans. The collect reuses the allocation (`Vec`'s in-place
/// collection of a same-layout item); nothing is kept, since the filter takes no item.
#[inline]
// `filter` would keep the old lifetime: the `None` of `filter_map` is what changes it.
#[allow(clippy::unnecessary_filter_map)]
fn recycle<'b>(mut v: Vec<&LidarScan>) -> Vec<&'b LidarScan> {
    v.clear();
    v.into_iter().filter_map(|_| None).collect()
}
