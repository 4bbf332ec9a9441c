//! Unit tests of the scenario loader.

use super::*;
use crate::geometry::Vec2;

#[test]
fn built_in_default_is_the_thesis_scenario_and_valid() {
    let s = Scenario::default();
    s.validate().unwrap();
    assert_eq!(s.n_agents(), 4);
    assert_eq!(s.guidance.w, -24.0);
    assert_eq!(s.max_steps(), 4000);
}

#[test]
fn an_empty_file_is_the_built_in_default() {
    assert_eq!(Scenario::from_toml_str("", "empty").unwrap(), Scenario::default());
}

#[test]
fn overrides_reach_scalars_agents_and_enums() {
    let mut s = Scenario::default();
    s.apply_overrides(&[
        "guidance.k_cone=2".into(),
        "agents.2.speed_mps=12".into(),
        "sensing.mode=lidar".into(),
        "scenario.name=x y".into(),
    ])
    .unwrap();
    assert_eq!(s.guidance.k_cone, 2.0);
    assert_eq!(s.agents[1].speed_mps, 12.0);
    assert_eq!(s.sensing.mode, SensingMode::Lidar);
    assert_eq!(s.scenario.name, "x y");
}

#[test]
fn an_unknown_override_key_is_named_in_the_error() {
    let mut s = Scenario::default();
    let e = s.apply_overrides(&["guidance.k_con=2".into()]).unwrap_err().to_string();
    assert!(e.contains("k_con"), "{e}");
    let e = s.apply_overrides(&["agents.9.speed_mps=2".into()]).unwrap_err().to_string();
    assert!(e.contains("agents"), "{e}");
}

#[test]
fn unknown_keys_in_a_file_are_rejected() {
    let e = Scenario::from_toml_str("[guidance]\nk_con = 1.0\n", "f").unwrap_err().to_string();
    assert!(e.contains("k_con"), "{e}");
}

/// The thesis with `[[obstacles]]` tables appended.
fn with_obstacles(tables: &str) -> Result<Scenario, ScenarioError> {
    Scenario::from_toml_str(tables, "obstacles").and_then(|s| s.validate().map(|()| s))
}

#[test]
fn obstacles_are_read_with_a_static_default_and_a_file_without_them_is_unchanged() {
    let s = with_obstacles(
        "[[obstacles]]\nposition_m = [60, 20]\nradius_m = 3\n\
         [[obstacles]]\nposition_m = [80, -30]\nradius_m = 2\nvelocity_mps = [0, 1.5]\n",
    )
    .unwrap();
    let o = s.obstacles();
    assert_eq!(o.len(), 2);
    assert_eq!((o[0].velocity_mps, o[0].radius_m), (Vec2::ZERO, 3.0));
    assert_eq!(o[1].centre_at(2.0), Vec2::new(80.0, -27.0));
    // Written out and read back, they survive; without them, nothing new is written.
    let back = Scenario::from_toml_str(&toml::to_string(&s).unwrap(), "back").unwrap();
    assert_eq!(back, s);
    assert!(!toml::to_string(&Scenario::default()).unwrap().contains("[[obstacles]]"));
}

#[test]
fn an_obstacle_that_overlaps_an_agent_a_link_or_the_target_at_the_start_is_named() {
    for (table, says) in [
        ("position_m = [13.6, 14]\nradius_m = 1", "overlaps agent 1"),
        // Between agents 2 (5, 8.6) and 3 (5, −8.6), clear of both.
        ("position_m = [5.5, 0]\nradius_m = 1", "overlaps the chain link (2, 3)"),
        ("position_m = [150, 144]\nradius_m = 1.5", "overlaps the target"),
        ("position_m = [60, 20]\nradius_m = 0", "must be > 0"),
        ("position_m = [60, 20]\nradius_m = nan", "must be finite"),
    ] {
        let e = with_obstacles(&format!("[[obstacles]]\n{table}\n")).unwrap_err().to_string();
        assert!(e.contains("obstacles.1") && e.contains(says), "{table}: {e}");
    }
}

#[test]
fn obstacle_tables_reject_what_they_would_not_use() {
    for (text, names) in [
        ("[[obstacles]]\nposition_m = [60, 20, 1]\nradius_m = 1\n", "exactly 2"),
        ("[[obstacles]]\nposition_m = [60, 20]\nradius_m = 1\nspeed_mps = 2\n", "speed_mps"),
        ("[[obstacles]]\nposition_m = [60, 20]\n", "radius_m"),
        ("obstacles = [1, 2]\n", "[[obstacles]]"),
        ("obstacles = 3\n", "obstacles"),
    ] {
        let e = with_obstacles(text).unwrap_err().to_string();
        assert!(e.contains(names), "{text}: {e}");
    }
}

#[test]
fn the_grip_damping_keys_are_validated_by_name() {
    for (set, key) in [
        ("guidance.grip_damping=-0.1", "guidance.grip_damping"),
        ("guidance.grip_damping_below=0", "guidance.grip_damping_below"),
        ("guidance.grip_damping_below=1.5", "guidance.grip_damping_below"),
        ("guidance.grip_max_graze_accel_mps2=0", "guidance.grip_max_graze_accel_mps2"),
        ("guidance.grip_damping_above_mps2=0", "guidance.grip_damping_above_mps2"),
        ("guidance.grip_damping_above_mps2=60", "guidance.grip_damping_above_mps2"),
    ] {
        let mut s = Scenario::default();
        s.apply_overrides(&[set.into()]).unwrap();
        let e = s.validate().unwrap_err().to_string();
        assert!(e.contains(key), "{set}: {e}");
    }
    let mut s = Scenario::default();
    s.apply_overrides(&["guidance.grip_damping=0".into()]).unwrap();
    s.validate().unwrap();
}

#[test]
fn the_target_accel_estimation_keys_are_validated_by_name() {
    for (sets, key) in [
        (
            vec!["estimation.estimate_target_accel=true", "estimation.known_target_accel=true"],
            "estimation.estimate_target_accel",
        ),
        (vec!["estimation.target_accel_noise_mps3=-1"], "estimation.target_accel_noise_mps3"),
        (vec!["estimation.init_sigma_target_accel_mps2=0"], "estimation.init_sigma_target_accel_mps2"),
    ] {
        let mut s = Scenario::default();
        s.apply_overrides(&sets.iter().map(|x| x.to_string()).collect::<Vec<_>>()).unwrap();
        let e = s.validate().unwrap_err().to_string();
        assert!(e.contains(key), "{sets:?}: {e}");
    }
}

mod mutations {
    //! Issue 11 item 5: mutated valid scenario files. The loader never panics, and a value
    //! it would not use is an error naming the key: every mutation either loads into a
    //! scenario that carries the mutated value, or is rejected with a message that names it.
    use super::super::{Scenario, ScenarioError};
    use proptest::prelude::*;
    use toml::{Table, Value};

    /// The shipped scenario files, as the mutations' starting points.
    const FILES: [&str; 4] = [
        include_str!("../../../scenarios/thesis.toml"),
        include_str!("../../../scenarios/thesis-lidar.toml"),
        include_str!("../../../scenarios/n3.toml"),
        include_str!("../../../scenarios/n6.toml"),
    ];

    #[derive(Debug, Clone)]
    enum Mutation {
        /// Replace a value with one of another type or out of range.
        Replace(Value),
        /// Append an element to an array.
        Push(Value),
        /// Drop an array's last element.
        Pop,
        /// Add an entry under a name the schema does not have.
        Extra(String, Value),
    }

    fn values() -> impl Strategy<Value = Value> {
        prop_oneof![
            Just(Value::Float(-1.0)),
            Just(Value::Float(0.0)),
            Just(Value::Float(1e300)),
            Just(Value::Float(f64::NAN)),
            Just(Value::Float(f64::INFINITY)),
            Just(Value::Float(0.5)),
            Just(Value::Integer(-3)),
            Just(Value::Integer(7)),
            Just(Value::Boolean(true)),
            Just(Value::String("lidar".into())),
            Just(Value::String("x".into())),
            Just(Value::Array(vec![Value::Float(1.0), Value::Float(2.0)])),
            Just(Value::Table(Table::new())),
        ]
    }

    fn mutation() -> impl Strategy<Value = Mutation> {
        prop_oneof![
            4 => values().prop_map(Mutation::Replace),
            2 => values().prop_map(Mutation::Push),
            1 => Just(Mutation::Pop),
            1 => ("[a-z_]{1,12}", values()).prop_map(|(k, v)| Mutation::Extra(k, v)),
        ]
    }

    /// Every path (dotted, arrays 1-based) to a value of the document, tables included.
    fn paths(v: &Value, prefix: &str, out: &mut Vec<String>) {
        let join = |k: &str| if prefix.is_empty() { k.to_string() } else { format!("{prefix}.{k}") };
        match v {
            Value::Table(t) => {
                for (k, x) in t {
                    out.push(join(k));
                    paths(x, &join(k), out);
                }
            }
            Value::Array(a) => {
                for (i, x) in a.iter().enumerate() {
                    if x.is_table() {
                        paths(x, &join(&(i + 1).to_string()), out);
                    }
                }
            }
            _ => {}
        }
    }

    fn get_mut<'a>(v: &'a mut Value, path: &str) -> Option<&'a mut Value> {
        path.split('.').try_fold(v, |cur, part| match cur {
            Value::Table(t) => t.get_mut(part),
            Value::Array(a) => part.parse::<usize>().ok().and_then(|i| a.get_mut(i.checked_sub(1)?)),
            _ => None,
        })
    }

    fn get<'a>(v: &'a Value, path: &str) -> Option<&'a Value> {
        path.split('.').try_fold(v, |cur, part| match cur {
            Value::Table(t) => t.get(part),
            Value::Array(a) => part.parse::<usize>().ok().and_then(|i| a.get(i.checked_sub(1)?)),
            _ => None,
        })
    }

    /// Whether the loaded scenario holds `want` where the file had it (numbers compared as
    /// numbers: an integer in the file is a float in the scenario).
    fn same(got: &Value, want: &Value) -> bool {
        match (got, want) {
            (Value::Float(a), Value::Integer(b)) => *a == *b as f64,
            (Value::Array(a), Value::Array(b)) => {
                a.len() == b.len() && a.iter().zip(b).all(|(x, y)| same(x, y))
            }
            (Value::Table(a), Value::Table(b)) => b.iter().all(|(k, y)| a.get(k).is_some_and(|x| same(x, y))),
            _ => got == want,
        }
    }

    /// Whether `key` under `path` is a key of the schema (the built-in scenario has them all).
    fn in_schema(path: &str, key: &str) -> bool {
        let defaults = Value::try_from(Scenario::default()).unwrap();
        let mut parts: Vec<&str> = if path.is_empty() { Vec::new() } else { path.split('.').collect() };
        if parts.first() == Some(&"obstacles") {
            return parts.len() == 2 && ["position_m", "radius_m", "velocity_mps"].contains(&key);
        }
        if parts.first() == Some(&"agents") && parts.len() > 1 {
            parts[1] = "1";
        }
        parts.push(key);
        get(&defaults, &parts.join(".")).is_some()
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 2000, ..ProptestConfig::default() })]
        #[test]
        fn a_mutated_scenario_is_used_as_written_or_rejected_naming_the_key(
            file in 0..FILES.len(), pick in any::<prop::sample::Index>(), m in mutation(),
        ) {
            let mut doc = Value::Table(toml::from_str::<Table>(FILES[file]).unwrap());
            let mut all = Vec::new();
            paths(&doc, "", &mut all);
            let path = pick.get(&all).clone();
            let slot = get_mut(&mut doc, &path).unwrap();
            // The key the error must name, and the value the scenario must then carry.
            let (key, expect): (String, Option<Value>) = match &m {
                Mutation::Replace(v) => {
                    *slot = v.clone();
                    (path.rsplit('.').next().unwrap().to_string(), Some(v.clone()))
                }
                Mutation::Push(v) => match slot {
                    Value::Array(a) => {
                        a.push(v.clone());
                        (path.rsplit('.').next().unwrap().to_string(), Some(slot.clone()))
                    }
                    _ => return Ok(()),
                },
                Mutation::Pop => match slot {
                    Value::Array(a) if !a.is_empty() => {
                        a.pop();
                        (path.rsplit('.').next().unwrap().to_string(), Some(slot.clone()))
                    }
                    _ => return Ok(()),
                },
                Mutation::Extra(k, v) => match slot {
                    Value::Table(t) if !t.contains_key(k) && !in_schema(&path, k) => {
                        t.insert(k.clone(), v.clone());
                        (k.clone(), None)
                    }
                    _ => return Ok(()),
                },
            };
            let text = match toml::to_string(&doc) {
                Ok(t) => t,
                Err(_) => return Ok(()), // not writable as TOML (a table before a value)
            };
            match Scenario::from_toml_str(&text, "mutated").and_then(|s| s.validate().map(|()| s)) {
                Ok(s) => {
                    let loaded = Value::try_from(&s).unwrap();
                    prop_assert!(expect.is_some(), "{path}: the unknown entry `{key}` was accepted\n{text}");
                    let want = expect.unwrap_or(Value::Boolean(false));
                    // Agents' tables carry their keys; a removed table entry (Pop of the
                    // agents list) is checked through the list itself.
                    let got = get(&loaded, &path);
                    prop_assert!(
                        got.is_some_and(|g| same(g, &want)),
                        "{path}: file has {want:?}, the scenario uses {got:?}\n{text}"
                    );
                }
                // A domain error: the value was read and checked (with the keys it is
                // checked against, e.g. a radius against the agents' positions).
                Err(ScenarioError::Invalid { .. }) => {}
                // A schema error: it must name the key it could not use.
                Err(e) => {
                    let msg = e.to_string();
                    let named = msg.contains(&key) || (path.starts_with("agents") && msg.contains("agents"));
                    prop_assert!(named, "{path} ({m:?}): the error does not name `{key}`: {msg}");
                }
            }
        }
    }
}

#[test]
fn the_solver_key_takes_structured_or_svd_and_names_itself_when_wrong() {
    assert_eq!(Scenario::default().guidance.solver, SolverKind::Structured);
    let s = Scenario::from_toml_str("[guidance]\nsolver = \"svd\"\n", "f").unwrap();
    assert_eq!(s.guidance.solver, SolverKind::Svd);
    let e = Scenario::from_toml_str("[guidance]\nsolver = \"qr\"\n", "f").unwrap_err().to_string();
    assert!(e.contains("solver") && e.contains("structured"), "{e}");
    let e = Scenario::default().apply_overrides(&["guidance.solver=qr".into()]).unwrap_err().to_string();
    assert!(e.contains("guidance.solver"), "{e}");
}

#[test]
fn the_avoidance_keys_are_validated_and_name_themselves() {
    for (key, value) in [
        ("guidance.obstacle_margin_m", "-0.5"),
        ("guidance.obstacle_horizon_s", "0"),
        ("guidance.obstacle_k", "-1"),
        ("guidance.obstacle_link_k", "0"),
        ("guidance.obstacle_max_accel_mps2", "nan"),
        ("guidance.obstacle_formation_horizon_s", "-1"),
        ("guidance.obstacle_formation_horizon_s", "inf"),
        ("guidance.obstacle_formation_k", "0"),
        ("guidance.obstacle_closing_speed_mps", "-1"),
        ("guidance.obstacle_closing_speed_mps", "nan"),
        ("guidance.obstacle_closing_k", "0"),
        ("guidance.grip_mouth_min_m", "-1"),
        ("guidance.grip_mouth_min_m", "inf"),
        ("guidance.obstacle_distance_k", "-1"),
        ("guidance.obstacle_distance_k", "nan"),
        ("guidance.obstacle_link_stop", "-1"),
        ("guidance.obstacle_link_stop", "inf"),
        ("guidance.grip_range_m", "0"),
        ("guidance.grip_range_m", "nan"),
        ("guidance.grip_cone_gate_m2", "0"),
        ("guidance.grip_cone_gate_m2", "-5"),
        ("guidance.grip_cone_gate_m2", "nan"),
    ] {
        let mut s = Scenario::default();
        let err = s.apply_overrides(&[format!("{key}={value}")]).and_then(|()| s.validate()).unwrap_err();
        assert!(err.to_string().contains(key), "{key}={value}: {err}");
    }
    let mut s = Scenario::default();
    s.apply_overrides(&["guidance.obstacle_margin_m=0".into()]).unwrap();
    s.validate().unwrap();
}

#[test]
fn clutter_per_scan_defaults_to_zero_and_is_bounded_by_a_scan_message() {
    assert_eq!(Scenario::default().sensing.clutter_per_scan, 0);
    let read = |v: &str| {
        Scenario::from_toml_str(&format!("[sensing]\nclutter_per_scan = {v}\n"), "c")
            .and_then(|s| s.validate().map(|()| s))
    };
    assert_eq!(read("50").unwrap().sensing.clutter_per_scan, 50);
    assert_eq!(read("1083").unwrap().sensing.clutter_per_scan, 1083);
    for bad in ["1084", "-1", "2.5", "\"many\""] {
        let e = read(bad).unwrap_err().to_string();
        assert!(e.contains("clutter_per_scan"), "{bad}: {e}");
    }
}

#[test]
fn the_open_end_frame_is_world_by_default_or_the_line_of_sight_and_names_itself_when_wrong() {
    use crate::scenario::OpenEndFrame;
    let g = Scenario::default().guidance;
    assert_eq!(g.open_end_frame, OpenEndFrame::World);
    assert_eq!((g.grip_range_m, g.obstacle_formation_horizon_s), (f64::INFINITY, 0.0));
    assert_eq!(g.grip_cone_gate_m2, f64::INFINITY);
    let s = Scenario::from_toml_str("[guidance]\nopen_end_frame = \"line_of_sight\"\n", "f").unwrap();
    assert_eq!(s.guidance.open_end_frame, OpenEndFrame::LineOfSight);
    let e = Scenario::from_toml_str("[guidance]\nopen_end_frame = \"body\"\n", "f").unwrap_err().to_string();
    assert!(e.contains("open_end_frame") || e.contains("line_of_sight"), "{e}");
    let mut s = Scenario::default();
    s.apply_overrides(&["guidance.open_end_frame=line_of_sight".into(), "guidance.grip_range_m=80".into()])
        .unwrap();
    s.validate().unwrap();
    assert_eq!((s.guidance.open_end_frame, s.guidance.grip_range_m), (OpenEndFrame::LineOfSight, 80.0));
}
