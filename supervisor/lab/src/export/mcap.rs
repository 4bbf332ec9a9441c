//! MCAP: one JSON channel per agent and kind (`/agent/1/state`, `/agent/1/command`, …),
//! the target's truth, fusion's estimate and obstacle tracks (`/fusion/track/<id>`), the diagnostics the thesis plots, and the run's
//! latency reports, faults and summary; every channel has a JSON schema. Log time is the
//! simulated time (tick · dt). The header and scenario are an MCAP metadata record
//! `recording`. JSON has no NaN: a non-finite value is `null`.

use super::ExportError;
use crate::record::{AgentRecord, CommandRecord, EstimateRecord, Recording, TruthRecord};
use serde::{Deserialize, Serialize};
use serde_json::{Value, json};
use std::collections::BTreeMap;
use std::path::Path;

/// A recorded value with the tick it belongs to.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Stamped<T> {
    /// k.
    pub tick: u64,
    /// k · dt, s.
    pub t_s: f64,
    /// The value's fields.
    #[serde(flatten)]
    pub value: T,
}

/// One obstacle at one tick (SPEC §13): its centre then, its constant velocity, its radius.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObstacleMsg {
    /// 1-based index in the scenario's `[[obstacles]]`.
    pub obstacle: u32,
    /// Centre, m.
    pub position_m: [f64; 2],
    /// Velocity, m/s.
    pub velocity_mps: [f64; 2],
    /// Radius R_o, m.
    pub radius_m: f64,
}

/// One of fusion's obstacle tracks at one tick (lidar; issue 14 item 3), on
/// `/fusion/track/<id>`: the recorded track and the distance from its centre that the
/// guidance keeps clear.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrackMsg {
    /// The track as recorded.
    #[serde(flatten)]
    pub track: lasso_core::obstacle::TrackSnapshot,
    /// `view_radius_m` + `guidance.obstacle_margin_m`, m.
    pub keep_out_m: f64,
}

/// The diagnostics of one tick (the thesis's plotted quantities), from the truth.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DiagnosticsMsg {
    /// `caging` or `gripping`.
    pub phase: String,
    /// The virtual point X, m.
    pub x_m: [f64; 2],
    /// y_X, m² (`null` where undefined).
    pub y_x_m2: Option<f64>,
    /// r_X, m.
    pub r_x_m: f64,
    /// θ_X, rad.
    pub theta_x_rad: f64,
    /// V_r,X, m/s.
    pub v_r_x_mps: f64,
    /// V_θ,X, m/s.
    pub v_theta_x_mps: f64,
    /// Chain link lengths r_12 …, m.
    pub chain_m: Vec<f64>,
    /// Open-end length r_1n, m.
    pub r_1n_m: f64,
    /// Open-end bearing θ_1n, rad.
    pub theta_1n_rad: f64,
}

fn num() -> Value {
    json!({"type": "number"})
}
fn int() -> Value {
    json!({"type": "integer"})
}
fn boolean() -> Value {
    json!({"type": "boolean"})
}
fn string() -> Value {
    json!({"type": "string"})
}
fn nullable(t: &str) -> Value {
    json!({"type": [t, "null"]})
}
fn numbers(len: Option<usize>) -> Value {
    match len {
        Some(n) => json!({"type": "array", "items": {"type": "number"}, "minItems": n, "maxItems": n}),
        None => json!({"type": "array", "items": {"type": "number"}}),
    }
}

/// A JSON schema of an object with `fields` (all required), stamped with tick and time.
fn object(title: &str, stamped: bool, fields: Vec<(&str, Value)>) -> Value {
    let mut props = serde_json::Map::new();
    if stamped {
        props.insert("tick".into(), int());
        props.insert("t_s".into(), num());
    }
    for (k, v) in fields {
        props.insert(k.into(), v);
    }
    let required: Vec<Value> = props.keys().map(|k| Value::from(k.as_str())).collect();
    json!({"$schema": "https://json-schema.org/draft/2020-12/schema", "title": title, "type": "object",
        "properties": props, "required": required})
}

/// The schemas, by name.
pub fn schemas() -> BTreeMap<&'static str, Value> {
    let state = object(
        "lasso.AgentState",
        true,
        vec![
            ("agent_id", int()),
            ("position_m", numbers(Some(2))),
            ("speed_mps", num()),
            ("heading_rad", num()),
            ("applied_u_alpha_radps", num()),
            ("applied_u_v_mps2", num()),
            ("limit_flags", int()),
            ("stamp_ns", int()),
        ],
    );
    let command = object(
        "lasso.Command",
        true,
        vec![
            ("agent_id", int()),
            ("phase", int()),
            ("flags", int()),
            ("u_alpha_radps", num()),
            ("u_v_mps2", num()),
            ("stamp_ns", int()),
            ("input_stamp_ns", int()),
        ],
    );
    let truth = object(
        "lasso.TargetTruth",
        true,
        vec![
            ("position_m", numbers(Some(2))),
            ("speed_mps", num()),
            ("heading_rad", num()),
            ("lateral_accel_mps2", num()),
            ("radius_m", num()),
            ("stamp_ns", int()),
        ],
    );
    let estimate = object(
        "lasso.Estimate",
        true,
        vec![
            ("valid", boolean()),
            ("fix_valid", boolean()),
            ("driving", boolean()),
            ("fix", numbers(Some(2))),
            ("mean", numbers(Some(4))),
            ("covariance", json!({"type": "array", "items": numbers(Some(4)), "minItems": 4, "maxItems": 4})),
            ("fixes", int()),
            ("missed_fixes", int()),
            ("stamp_ns", int()),
        ],
    );
    let diagnostics = object(
        "lasso.Diagnostics",
        true,
        vec![
            ("phase", string()),
            ("x_m", numbers(Some(2))),
            ("y_x_m2", nullable("number")),
            ("r_x_m", num()),
            ("theta_x_rad", num()),
            ("v_r_x_mps", num()),
            ("v_theta_x_mps", num()),
            ("chain_m", numbers(None)),
            ("r_1n_m", num()),
            ("theta_1n_rad", num()),
        ],
    );
    let latency = object(
        "lasso.LatencyReport",
        false,
        vec![
            ("agent_id", int()),
            ("count", int()),
            ("deadline_misses", int()),
            ("held_ticks", int()),
            ("straight_ticks", int()),
            ("p50_us", num()),
            ("p90_us", num()),
            ("p99_us", num()),
            ("max_us", num()),
            ("hop_p50_us", nullable("number")),
            ("hop_p99_us", nullable("number")),
            ("worst_late_us", num()),
            ("hot_path_allocations", nullable("integer")),
            ("realtime", boolean()),
            ("window_ticks", int()),
            ("buckets", numbers(None)),
            ("window_max_us", numbers(None)),
            ("window_late_us", numbers(None)),
        ],
    );
    let fault = object(
        "lasso.Fault",
        false,
        vec![
            ("process", string()),
            ("pid", int()),
            ("cause", string()),
            ("at_s", num()),
            ("tick", int()),
            ("detected_after_ms", num()),
            ("detected_by", string()),
            ("recovered_after_ms", nullable("number")),
            ("policy", string()),
            ("action", string()),
        ],
    );
    let obstacle = object(
        "lasso.Obstacle",
        true,
        vec![
            ("obstacle", int()),
            ("position_m", numbers(Some(2))),
            ("velocity_mps", numbers(Some(2))),
            ("radius_m", num()),
        ],
    );
    let track = object(
        "lasso.ObstacleTrack",
        true,
        vec![
            ("id", int()),
            ("confirmed", boolean()),
            ("hits", int()),
            ("unseen_s", num()),
            ("centre_m", numbers(Some(2))),
            ("velocity_mps", numbers(Some(2))),
            ("radius_m", num()),
            ("sigmas", numbers(Some(5))),
            ("view_radius_m", num()),
            ("keep_out_m", num()),
        ],
    );
    // The summary grows fields over time: an open object.
    let summary = json!({"$schema": "https://json-schema.org/draft/2020-12/schema", "title": "lasso.RunSummary",
        "type": "object", "description": "the run summary, the fields of `lasso sim --json`"});
    BTreeMap::from([
        ("lasso.AgentState", state),
        ("lasso.Command", command),
        ("lasso.TargetTruth", truth),
        ("lasso.Estimate", estimate),
        ("lasso.Diagnostics", diagnostics),
        ("lasso.LatencyReport", latency),
        ("lasso.Fault", fault),
        ("lasso.Obstacle", obstacle),
        ("lasso.ObstacleTrack", track),
        ("lasso.RunSummary", summary),
    ])
}

struct Out {
    writer: mcap::Writer<std::io::BufWriter<std::fs::File>>,
    schema_ids: BTreeMap<&'static str, u16>,
    channels: BTreeMap<String, u16>,
    sequence: u32,
}

impl Out {
    fn write(
        &mut self,
        topic: &str,
        schema: &'static str,
        time_ns: u64,
        value: &impl Serialize,
    ) -> Result<(), String> {
        let id = match self.channels.get(topic) {
            Some(id) => *id,
            None => {
                let sid = self.schema_ids[schema];
                let id = self
                    .writer
                    .add_channel(sid, topic, "json", &BTreeMap::new())
                    .map_err(|e| e.to_string())?;
                self.channels.insert(topic.to_string(), id);
                id
            }
        };
        let data = serde_json::to_vec(value).map_err(|e| e.to_string())?;
        self.sequence += 1;
        let header = mcap::records::MessageHeader {
            channel_id: id,
            sequence: self.sequence,
            log_time: time_ns,
            publish_time: time_ns,
        };
        self.writer.write_to_known_channel(&header, &data).map_err(|e| e.to_string())
    }
}

fn stamped<T: Clone>(tick: u64, t_s: f64, value: &T) -> Stamped<T> {
    Stamped { tick, t_s, value: value.clone() }
}

/// Writes `rec` to `path` as MCAP.
pub fn write_mcap(rec: &Recording, path: &Path) -> Result<(), ExportError> {
    let scenario = rec.scenario()?;
    let lambda = scenario.lambda_weights();
    let obstacles = scenario.obstacles();
    let margin_m = scenario.guidance.obstacle_margin_m;
    let merr = |message: String| ExportError::Mcap { path: path.display().to_string(), message };
    let file = std::fs::File::create(path)
        .map_err(|source| ExportError::Io { path: path.display().to_string(), source })?;
    let options = mcap::WriteOptions::new().compression(None).profile("");
    let mut writer = options.create(std::io::BufWriter::new(file)).map_err(|e| merr(e.to_string()))?;
    let mut schema_ids = BTreeMap::new();
    for (name, schema) in schemas() {
        let bytes = serde_json::to_vec(&schema).map_err(|e| merr(e.to_string()))?;
        schema_ids
            .insert(name, writer.add_schema(name, "jsonschema", &bytes).map_err(|e| merr(e.to_string()))?);
    }
    let h = &rec.header;
    let meta = BTreeMap::from([
        ("lasso_version".to_string(), h.lasso_version.clone()),
        ("format_version".to_string(), h.format_version.to_string()),
        ("protocol_version".to_string(), h.protocol_version.to_string()),
        ("source".to_string(), h.source.clone()),
        ("run_id".to_string(), format!("{:016x}", h.run_id)),
        ("scenario_toml".to_string(), h.scenario_toml.clone()),
    ]);
    writer
        .write_metadata(&mcap::records::Metadata { name: "recording".into(), metadata: meta })
        .map_err(|e| merr(e.to_string()))?;
    let mut out = Out { writer, schema_ids, channels: BTreeMap::new(), sequence: 0 };
    let mut last_ns = 0;
    for f in &rec.ticks {
        let ns = (f.t_s * 1e9).round() as u64;
        last_ns = ns;
        let (k, t) = (f.tick, f.t_s);
        for s in &f.states {
            out.write(&format!("/agent/{}/state", s.agent_id), "lasso.AgentState", ns, &stamped(k, t, s))
                .map_err(merr)?;
        }
        for s in &f.next_states {
            out.write(
                &format!("/agent/{}/next_state", s.agent_id),
                "lasso.AgentState",
                ns,
                &stamped(k, t, s),
            )
            .map_err(merr)?;
        }
        for c in &f.commands {
            out.write(&format!("/agent/{}/command", c.agent_id), "lasso.Command", ns, &stamped(k, t, c))
                .map_err(merr)?;
        }
        out.write("/target/truth", "lasso.TargetTruth", ns, &stamped(k, t, &f.truth)).map_err(merr)?;
        if let Some(e) = &f.estimate {
            out.write("/fusion/estimate", "lasso.Estimate", ns, &stamped(k, t, e)).map_err(merr)?;
        }
        let msgs = f.to_messages(h.run_id);
        let d = msgs.record(&lambda).diag;
        let phase = lasso_core::messages::Phase::from_wire(f.phase).map_or("unknown", |p| p.name());
        let diag = DiagnosticsMsg {
            phase: phase.into(),
            x_m: [d.x.x, d.x.y],
            y_x_m2: d.y_x_m2(),
            r_x_m: d.rel_x.r_m,
            theta_x_rad: d.rel_x.theta_rad,
            v_r_x_mps: d.rel_x.v_r_mps,
            v_theta_x_mps: d.rel_x.v_theta_mps,
            chain_m: d.chain_m.clone(),
            r_1n_m: d.r_1n_m(),
            theta_1n_rad: d.theta_1n_rad(),
        };
        out.write("/diagnostics", "lasso.Diagnostics", ns, &stamped(k, t, &diag)).map_err(merr)?;
        for (i, o) in obstacles.iter().enumerate() {
            let c = o.centre_at(t);
            let msg = ObstacleMsg {
                obstacle: i as u32 + 1,
                position_m: [c.x, c.y],
                velocity_mps: [o.velocity_mps.x, o.velocity_mps.y],
                radius_m: o.radius_m,
            };
            out.write(&format!("/obstacle/{}", i + 1), "lasso.Obstacle", ns, &stamped(k, t, &msg))
                .map_err(merr)?;
        }
        for tr in &f.tracks {
            let msg = TrackMsg { track: *tr, keep_out_m: tr.view_radius_m + margin_m };
            out.write(&format!("/fusion/track/{}", tr.id), "lasso.ObstacleTrack", ns, &stamped(k, t, &msg))
                .map_err(merr)?;
        }
    }
    for l in &rec.latency {
        out.write("/run/latency", "lasso.LatencyReport", last_ns, l).map_err(merr)?;
    }
    for fault in &rec.faults {
        out.write("/run/fault", "lasso.Fault", (fault.at_s * 1e9).round().max(0.0) as u64, fault)
            .map_err(merr)?;
    }
    if let Some(s) = &rec.summary {
        out.write("/run/summary", "lasso.RunSummary", last_ns, s).map_err(merr)?;
    }
    out.writer.finish().map_err(|e| merr(e.to_string()))?;
    Ok(())
}

/// The types of the per-tick channels, for readers of the MCAP (tests).
pub type StateMsg = Stamped<AgentRecord>;
/// See [`StateMsg`].
pub type CommandMsg = Stamped<CommandRecord>;
/// See [`StateMsg`].
pub type TruthMsg = Stamped<TruthRecord>;
/// See [`StateMsg`].
pub type EstimateMsg = Stamped<EstimateRecord>;
/// See [`StateMsg`].
pub type ObstacleTrackMsg = Stamped<TrackMsg>;

#[cfg(test)]
mod tests {
    use super::*;

    fn check(schema: &Value, value: &Value) {
        let props = schema["properties"].as_object().unwrap();
        let obj = value.as_object().unwrap();
        for (k, v) in obj {
            let t = &props.get(k).unwrap_or_else(|| panic!("{k} not in {}", schema["title"]))["type"];
            let ok = |name: &str| t == name || t.as_array().is_some_and(|a| a.iter().any(|x| x == name));
            let fits = match v {
                Value::Null => ok("null"),
                Value::Bool(_) => ok("boolean"),
                Value::Number(n) if n.is_u64() || n.is_i64() => ok("integer") || ok("number"),
                Value::Number(_) => ok("number"),
                Value::String(_) => ok("string"),
                Value::Array(_) => ok("array"),
                Value::Object(_) => ok("object"),
            };
            assert!(fits, "{k} = {v} does not fit {t} in {}", schema["title"]);
        }
        for k in props.keys() {
            assert!(obj.contains_key(k), "{k} of {} missing", schema["title"]);
        }
    }

    #[test]
    fn every_message_matches_its_schema() {
        let s = schemas();
        let a = AgentRecord {
            agent_id: 1,
            position_m: [1.0, 2.0],
            speed_mps: 10.0,
            heading_rad: 1.0,
            applied_u_alpha_radps: 0.1,
            applied_u_v_mps2: 0.2,
            limit_flags: 0,
            stamp_ns: 5,
        };
        check(&s["lasso.AgentState"], &serde_json::to_value(stamped(3, 0.03, &a)).unwrap());
        let c = CommandRecord {
            agent_id: 1,
            phase: 0,
            flags: 0,
            u_alpha_radps: 0.1,
            u_v_mps2: 0.2,
            stamp_ns: 1,
            input_stamp_ns: 0,
        };
        check(&s["lasso.Command"], &serde_json::to_value(stamped(3, 0.03, &c)).unwrap());
        let t = TruthRecord {
            position_m: [0.0; 2],
            speed_mps: 1.0,
            heading_rad: 0.0,
            lateral_accel_mps2: 0.0,
            radius_m: 3.0,
            stamp_ns: 0,
        };
        check(&s["lasso.TargetTruth"], &serde_json::to_value(stamped(3, 0.03, &t)).unwrap());
        let e = EstimateRecord {
            valid: true,
            fix_valid: false,
            driving: true,
            fix: [0.0; 2],
            mean: [0.0; 4],
            covariance: [[0.0; 4]; 4],
            fixes: 1,
            missed_fixes: 0,
            stamp_ns: 0,
        };
        check(&s["lasso.Estimate"], &serde_json::to_value(stamped(3, 0.03, &e)).unwrap());
        let d = DiagnosticsMsg {
            phase: "caging".into(),
            x_m: [0.0; 2],
            y_x_m2: None,
            r_x_m: 1.0,
            theta_x_rad: 0.0,
            v_r_x_mps: 0.0,
            v_theta_x_mps: 0.0,
            chain_m: vec![1.0],
            r_1n_m: 2.0,
            theta_1n_rad: 0.0,
        };
        check(&s["lasso.Diagnostics"], &serde_json::to_value(stamped(3, 0.03, &d)).unwrap());
        let f = lasso_processes::faults::FaultReport::new(
            "fusion".into(),
            4711,
            "scheduled",
            1.0,
            100,
            lasso_processes::faults::OnDeath::Abort.name(),
            "x",
        );
        check(&s["lasso.Fault"], &serde_json::to_value(&f).unwrap());
        let o = ObstacleMsg { obstacle: 1, position_m: [1.0, 2.0], velocity_mps: [0.0, 0.5], radius_m: 2.0 };
        check(&s["lasso.Obstacle"], &serde_json::to_value(stamped(3, 0.03, &o)).unwrap());
        let tr = TrackMsg {
            track: lasso_core::obstacle::TrackSnapshot { id: 2, confirmed: true, ..Default::default() },
            keep_out_m: 3.0,
        };
        check(&s["lasso.ObstacleTrack"], &serde_json::to_value(stamped(3, 0.03, &tr)).unwrap());
        let l = crate::record::LatencyRecord::from(&lasso_core::messages::LatencyReport::default());
        check(&s["lasso.LatencyReport"], &serde_json::to_value(l).unwrap());
    }
}
