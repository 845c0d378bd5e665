//! The effective scenario as a file: what a run folder's `scenario.toml` holds. Every default
//! validation applied is written out, so the file means the same under a later version whose
//! defaults differ, and loading it again gives the same [`Scenario`] (a replay).

use super::attack::attack_with_defaults;
use super::checks::Checker;
use super::schema::{ObserverGainEntry, ScenarioFile};
use super::{emulator_settings, validate, ConfigError, CERTIFICATE_CLOCK_DEFAULT};
use crate::core::scenario::Scenario;

/// `raw` validated, with every default written out, and the scenario both describe. Keys
/// without a value the schema accepts (unbounded `u_min`/`u_max`, an unlimited
/// `radar_range`) and alternatives of a given key (`taus` next to `tau`, `initial_speeds`,
/// `period` next to `frequency`) stay as written.
pub fn with_defaults(
    raw: &ScenarioFile,
    file: &str,
) -> Result<(ScenarioFile, Scenario), ConfigError> {
    let scn = validate(raw, file)?;
    let ck = Checker { file };
    let mut f = raw.clone();
    f.scenario.v2v_dt.get_or_insert(raw.scenario.control_dt);
    let v = &mut f.vehicle;
    if v.tau.is_none() && v.taus.is_none() {
        v.tau = scn.taus.first().copied();
    }
    v.c.get_or_insert_with(|| {
        (0..scn.c_rows)
            .map(|r| (0..3).map(|c| scn.c[(r, c)]).collect())
            .collect()
    });
    v.length.get_or_insert(scn.vehicle_length);
    let p = &mut f.platoon;
    p.initial_positions
        .get_or_insert_with(|| scn.initial_positions.clone());
    if p.initial_speed.is_none() && p.initial_speeds.is_none() {
        p.initial_speed = scn.initial_speeds.first().copied();
    }
    let l = &mut f.leader;
    l.initial_position.get_or_insert(scn.leader_position);
    l.initial_speed.get_or_insert(scn.leader_speed);
    l.initial_accel
        .get_or_insert(scn.leader_profile.initial_accel);
    let g = &mut f.gains;
    g.k.get_or_insert_with(|| scn.k.iter().copied().collect());
    // Without G validation accepts one output only, and the default is its column.
    g.g.get_or_insert_with(|| ObserverGainEntry::Column((0..3).map(|r| scn.g[(r, 0)]).collect()));
    let c = &mut f.controller;
    c.strategy = Some(scn.strategy);
    c.reweight = Some(scn.reweight);
    c.radar_poles = Some(scn.radar_poles.to_vec());
    c.initial_estimation_error = Some(scn.initial_estimation_error.iter().copied().collect());
    let n = &mut f.noise;
    n.seed = Some(scn.noise.seed);
    n.sensor_std = Some(scn.noise.sensor_std);
    n.radar_std = Some(scn.noise.radar_std);
    f.attack = attack_with_defaults(&ck, &raw.attack, &scn.timing)?;
    let settings = emulator_settings(raw, file)?;
    let e = &mut f.emulator;
    e.on_vehicle_loss = Some(settings.on_vehicle_loss);
    e.brake_decel = Some(settings.brake_decel);
    e.peer_timeout = Some(settings.peer_timeout);
    f.certificate.clock.get_or_insert(CERTIFICATE_CLOCK_DEFAULT);
    Ok((f, scn))
}

/// The text of `scenario.toml` for `raw` (named `file` in messages): [`with_defaults`] as
/// TOML, floats in shortest round-trip form.
pub fn effective_text(raw: &ScenarioFile, file: &str) -> Result<String, ConfigError> {
    let (full, _) = with_defaults(raw, file)?;
    toml::to_string(&full).map_err(|e| ConfigError::Encode {
        file: file.into(),
        message: e.to_string(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{parse_scenario_file, ScenarioFile};

    fn replayed(raw: &ScenarioFile, file: &str) -> (Scenario, Scenario) {
        let text = effective_text(raw, file).unwrap_or_else(|e| panic!("{file}: {e}"));
        let again = parse_scenario_file(&text, "scenario.toml")
            .and_then(|r| validate(&r, file))
            .unwrap_or_else(|e| panic!("{file}: {e}\n{text}"));
        // Writing the written file again changes nothing: every default is already there.
        let twice = parse_scenario_file(&text, file)
            .and_then(|r| effective_text(&r, file))
            .unwrap_or_default();
        assert_eq!(twice, text, "{file}");
        (validate(raw, file).unwrap_or_else(|e| panic!("{e}")), again)
    }

    #[test]
    fn every_shipped_scenario_reads_back_the_same() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("config");
        let mut seen = 0;
        for entry in std::fs::read_dir(&dir).into_iter().flatten().flatten() {
            let path = entry.path();
            let name = path.display().to_string();
            if !name.ends_with(".toml") || name.contains("campaign") {
                continue;
            }
            let raw = crate::config::load_scenario_file(&path).unwrap_or_else(|e| panic!("{e}"));
            let (a, b) = replayed(&raw, &name);
            assert_eq!(a, b, "{name}");
            seen += 1;
        }
        assert!(seen >= 3, "{seen} scenarios");
    }

    #[test]
    fn minimal_and_generator_scenarios_get_every_default_written() {
        let base = "[scenario]\nduration = 4.0\n[platoon]\nfollowers = 3\ngap = 5.0\n";
        for extra in [
            "",
            "[attack]\ngenerator = \"periodic\"\nfrequency = 0.5\nduty = 0.3\nbernoulli = 0.1\n",
            "[attack]\ngenerator = \"random\"\nfrequency = 0.5\nfraction = 0.3\nseed = 7\n",
            "[vehicle]\ntaus = [0.5, 0.6, 0.7]\n[platoon]\nfollowers = 3\ngap = 5.0\ninitial_speeds = [1.0, 2.0, 3.0]\n",
        ] {
            let text = if extra.contains("[platoon]") {
                format!("[scenario]\nduration = 4.0\n{extra}")
            } else {
                format!("{base}{extra}")
            };
            let raw = parse_scenario_file(&text, "t.toml").unwrap_or_else(|e| panic!("{e}"));
            let (a, b) = replayed(&raw, "t.toml");
            assert_eq!(a, b, "{text}");
            let (full, _) = with_defaults(&raw, "t.toml").unwrap_or_else(|e| panic!("{e}"));
            assert!(full.scenario.v2v_dt.is_some() && full.gains.k.is_some());
            assert!(full.controller.strategy.is_some() && full.emulator.peer_timeout.is_some());
            if text.contains("[attack]\ngenerator = \"random\"") {
                assert!(full.attack.t0.is_some() && full.attack.stop == Some(4.0));
            }
            if let [delay, fdi, burst, latency] = &full.attack.rule[..] {
                // The generator's own keys are written, but not as the delay's jitter.
                assert!(delay.window.t0.is_some() && delay.window.stop == Some(4.0));
                assert_eq!(delay.window.jitter, Some(0.0));
                assert_eq!(delay.window.seed, Some(0));
                assert_eq!((fdi.u_bias, fdi.ramp.clone()), (Some(0.0), Some(vec![0.0; 3])));
                assert_eq!((burst.loss_good, burst.loss_bad), (Some(0.0), Some(1.0)));
                assert_eq!(latency.window.jitter, Some(0.001));
                assert!(latency.window.targets.is_some() && latency.window.start.is_none());
            } else if text.contains("attack.rule") {
                panic!("four rules: {:?}", full.attack.rule);
            }
        }
    }
}
