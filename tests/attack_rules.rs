//! The attack rules of `[[attack.rule]]` (docs/attacks.md): hand-computed delivery steps and
//! contents on a 3-vehicle platoon per kind, the documented composition order, seeded kinds
//! reproducing, the kinds that must equal no attack, and what `platoon analyze` accepts.

use nalgebra::Vector3;
use platoon_emu::analysis::modes::{check_supported, ModesError};
use platoon_emu::config::parse_scenario;
use platoon_emu::core::{AttackGate, Gate, Link, Network, Scenario, V2vMessage};
use platoon_emu::sim::simulate_trajectory;

/// A 3-follower plf platoon at control_dt = 0.1 s (steps are tenths of a second) with `attack`
/// appended.
fn platoon3(attack: &str) -> Scenario {
    let text = format!(
        "[scenario]\nduration = 2.0\nplant_dt = 0.01\ncontrol_dt = 0.1\n\
         [platoon]\nfollowers = 3\ngap = 5.0\ninitial_speed = 10.0\n{attack}"
    );
    parse_scenario(&text, "t.toml").unwrap_or_else(|e| panic!("{e}"))
}

/// The packet `sender` sends at step `k`: its position encodes both, `100 sender + k`.
fn packet(sender: usize, k: u64) -> V2vMessage {
    V2vMessage {
        sender,
        step: k,
        state: Vector3::new(100.0 * sender as f64 + k as f64, 1.0, 0.0),
        u: 0.0,
    }
}

/// One delivery: before control step `at`, on `from -> to`, the packet stamped `step` whose
/// position is `p`.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Delivery {
    at: u64,
    from: usize,
    to: usize,
    step: u64,
    p: f64,
}

/// Drives the scenario's gate as the simulator does over steps 0..steps (every sender sends
/// every step) and returns every delivery on `link`.
fn deliveries(scn: &Scenario, link: (usize, usize), steps: u64) -> Vec<Delivery> {
    let network = Network::new(scn);
    let mut gate = AttackGate::new(scn);
    let mut out = Vec::new();
    let mut note = |at: u64, l: Link, m: V2vMessage| {
        if (l.from, l.to) == link {
            out.push(Delivery {
                at,
                from: l.from,
                to: l.to,
                step: m.step,
                p: m.state[0],
            });
        }
    };
    for k in 0..steps {
        for sender in (1..=scn.followers()).chain([0]) {
            let r = network.fan_out(&mut gate, &packet(sender, k), |l, m| {
                if let Some(m) = m {
                    note(k + 1, l, m);
                }
                Ok::<(), ()>(())
            });
            assert_eq!(r, Ok(()));
        }
        let r = gate.release(k + 1, |l, m| {
            note(k + 1, l, m);
            Ok::<(), ()>(())
        });
        assert_eq!(r, Ok(()));
    }
    out
}

/// `(delivered before step, stamped step, position - 100 from)` of each delivery.
fn short(d: &[Delivery]) -> Vec<(u64, u64, f64)> {
    d.iter()
        .map(|d| (d.at, d.step, d.p - 100.0 * d.from as f64))
        .collect()
}

/// The genuine schedule: packet k arrives before step k + 1, as sent.
fn genuine(steps: u64) -> Vec<(u64, u64, f64)> {
    (0..steps).map(|k| (k + 1, k, k as f64)).collect()
}

const WINDOW: &str = "windows = [[0.2, 0.5]]\n";

#[test]
fn dos_withholds_the_window_packets_on_its_targets_only() {
    let scn = platoon3(&format!(
        "[[attack.rule]]\nkind = \"dos\"\n{WINDOW}targets = [[0, 1]]\n"
    ));
    let d = short(&deliveries(&scn, (0, 1), 7));
    assert_eq!(
        d,
        [(1, 0, 0.0), (2, 1, 1.0), (6, 5, 5.0), (7, 6, 6.0)],
        "steps 2, 3, 4 are sent inside [0.2, 0.5)"
    );
    assert_eq!(short(&deliveries(&scn, (1, 2), 7)), genuine(7));
}

#[test]
fn delay_hands_packets_over_at_the_first_step_after_their_arrival() {
    // 0.25 s after t_k: used from step k + 3 (t_k + 0.3 is the first step at or after arrival).
    let scn = platoon3(&format!(
        "[[attack.rule]]\nkind = \"delay\"\ndelay = 0.25\n{WINDOW}"
    ));
    let d = short(&deliveries(&scn, (0, 1), 8));
    assert_eq!(
        d,
        [
            (1, 0, 0.0),
            (2, 1, 1.0),
            (5, 2, 2.0),
            (6, 5, 5.0),
            (6, 3, 3.0),
            (7, 6, 6.0),
            (7, 4, 4.0),
            (8, 7, 7.0)
        ]
    );
    // Exactly one control period late is on time: a delay of at most control_dt changes nothing.
    let scn = platoon3(&format!(
        "[[attack.rule]]\nkind = \"delay\"\ndelay = 0.1\n{WINDOW}"
    ));
    assert_eq!(short(&deliveries(&scn, (2, 3), 8)), genuine(8));
}

#[test]
fn queue_releases_the_window_at_its_end_newest_first_of_each_link() {
    let scn = platoon3(&format!("[[attack.rule]]\nkind = \"queue\"\n{WINDOW}"));
    // Packets 2, 3, 4 are held until step 5 (t = 0.5, the window's end): packet 4 is then
    // on time, and the receiver keeps only the newest of a held burst, so 2 and 3 are handed
    // over as packet 3.
    assert_eq!(
        short(&deliveries(&scn, (1, 2), 7)),
        [
            (1, 0, 0.0),
            (2, 1, 1.0),
            (5, 4, 4.0),
            (5, 3, 3.0),
            (6, 5, 5.0),
            (7, 6, 6.0)
        ]
    );
}

#[test]
fn replay_forwards_the_senders_packet_of_lag_earlier_stamped_now() {
    let scn = platoon3(&format!(
        "[[attack.rule]]\nkind = \"replay\"\nlag = 0.2\n{WINDOW}"
    ));
    assert_eq!(
        short(&deliveries(&scn, (0, 2), 6)),
        [
            (1, 0, 0.0),
            (2, 1, 1.0),
            (3, 2, 0.0),
            (4, 3, 1.0),
            (5, 4, 2.0),
            (6, 5, 5.0)
        ]
    );
    // A lag reaching before the run's start has nothing to replay: withheld.
    let scn = platoon3(&format!(
        "[[attack.rule]]\nkind = \"replay\"\nlag = 0.5\n{WINDOW}"
    ));
    assert_eq!(
        short(&deliveries(&scn, (0, 2), 4)),
        [(1, 0, 0.0), (2, 1, 1.0)]
    );
}

#[test]
fn fdi_adds_bias_and_ramp_since_the_window_start() {
    let scn = platoon3(&format!(
        "[[attack.rule]]\nkind = \"fdi\"\nbias = [1.0, 0.0, 0.0]\nramp = [10.0, 0.0, 0.0]\n\
         u_bias = 0.5\n{WINDOW}targets = \"leader\"\n"
    ));
    let d = short(&deliveries(&scn, (0, 3), 6));
    let expect = [0.0, 1.0, 3.0, 5.0, 7.0, 5.0];
    assert_eq!(d.len(), 6);
    for ((at, step, p), want) in d.iter().zip(expect) {
        assert_eq!(*at, step + 1);
        assert!((p - want).abs() < 1e-9, "step {step}: {p} vs {want}");
    }
    assert_eq!(short(&deliveries(&scn, (2, 3), 6)), genuine(6));
}

#[test]
fn burst_loss_follows_its_chain() {
    // Always flips state, loses every packet in the bad state: bad, good, bad, ...
    let scn = platoon3(
        "[[attack.rule]]\nkind = \"burst_loss\"\np_good_bad = 1.0\np_bad_good = 1.0\n\
         loss_good = 0.0\nloss_bad = 1.0\n",
    );
    assert_eq!(
        short(&deliveries(&scn, (1, 2), 6)),
        [(2, 1, 1.0), (4, 3, 3.0), (6, 5, 5.0)]
    );
}

#[test]
fn latency_delays_every_link_always() {
    let scn = platoon3("[[attack.rule]]\nkind = \"latency\"\nbase = 0.15\n");
    let want: Vec<_> = (0..6).map(|k| (k + 2, k, k as f64)).collect();
    assert_eq!(short(&deliveries(&scn, (2, 3), 7))[..6], want[..]);
}

#[test]
fn rules_compose_in_file_order() {
    let queue = format!("[[attack.rule]]\nkind = \"queue\"\n{WINDOW}");
    let delay = format!("[[attack.rule]]\nkind = \"delay\"\ndelay = 0.25\n{WINDOW}");
    // queue then delay: released at the window's end, then 0.25 s more (t = 0.75: step 8).
    let qd = deliveries(&platoon3(&format!("{queue}{delay}")), (0, 1), 9);
    assert_eq!(
        short(&qd)[2..],
        [
            (6, 5, 5.0),
            (7, 6, 6.0),
            (8, 7, 7.0),
            (8, 4, 4.0),
            (9, 8, 8.0)
        ]
    );
    // delay then queue: the later of t_k + 0.25 and the window's end (packet 2: 0.5, step 5;
    // packet 3: 0.55, step 6; packet 4: 0.65, step 7).
    let dq = deliveries(&platoon3(&format!("{delay}{queue}")), (0, 1), 8);
    assert_eq!(
        short(&dq)[2..],
        [
            (5, 2, 2.0),
            (6, 5, 5.0),
            (6, 3, 3.0),
            (7, 6, 6.0),
            (7, 4, 4.0),
            (8, 7, 7.0)
        ]
    );
    // A dos first withholds: the fdi after it never sees the packet.
    let dos = format!("[[attack.rule]]\nkind = \"dos\"\n{WINDOW}");
    let fdi = format!("[[attack.rule]]\nkind = \"fdi\"\nbias = [1.0, 0.0, 0.0]\n{WINDOW}");
    let d = short(&deliveries(&platoon3(&format!("{dos}{fdi}")), (0, 1), 6));
    assert_eq!(d, [(1, 0, 0.0), (2, 1, 1.0), (6, 5, 5.0)]);
    // replay then fdi alters the replayed packet; fdi then replay replaces the altered one.
    let replay = format!("[[attack.rule]]\nkind = \"replay\"\nlag = 0.2\n{WINDOW}");
    let rf = short(&deliveries(&platoon3(&format!("{replay}{fdi}")), (0, 1), 4));
    let fr = short(&deliveries(&platoon3(&format!("{fdi}{replay}")), (0, 1), 4));
    assert_eq!(rf[2], (3, 2, 1.0));
    assert_eq!(fr[2], (3, 2, 0.0));
    // The [attack] section comes before every rule.
    let scn = platoon3(&format!("[attack]\nwindows = [[0.2, 0.3]]\n{delay}"));
    let d = short(&deliveries(&scn, (0, 1), 5));
    assert_eq!(d[..2], [(1, 0, 0.0), (2, 1, 1.0)]);
    assert!(d.iter().all(|x| x.1 != 2), "{d:?}");
}

/// Trajectories of the 2 s platoon (CSV-like text of every row, bit-exact floats).
fn rows(scn: &Scenario) -> Vec<String> {
    let t = simulate_trajectory(scn).unwrap_or_else(|e| panic!("{e}"));
    t.rows
        .iter()
        .map(|r| format!("{},{},{},{},{},{}", r.t, r.p, r.v, r.u, r.mode, r.attacked))
        .collect()
}

/// The same platoon at 100 Hz with a leader that brakes, so that stale data shows.
fn braking(attack: &str) -> Scenario {
    let text = format!(
        "[scenario]\nduration = 4.0\nstale_after = 3\n\
         [platoon]\nfollowers = 3\ngap = 5.0\ninitial_speed = 10.0\n\
         [leader]\nprofile = [{{ t = 0.5, accel = -2.0 }}, {{ t = 2.0, accel = 0.0 }}]\n{attack}"
    );
    parse_scenario(&text, "t.toml").unwrap_or_else(|e| panic!("{e}"))
}

#[test]
fn neutral_rules_equal_no_attack_bit_for_bit() {
    let none = rows(&braking(""));
    for rule in [
        "kind = \"replay\"\nlag = 0.0\nwindows = [[0.3, 3.0]]",
        "kind = \"fdi\"\nbias = [0.0, 0.0, 0.0]\nwindows = [[0.3, 3.0]]",
        "kind = \"delay\"\ndelay = 0.004\njitter = 0.006\nwindows = [[0.3, 3.0]]",
        "kind = \"latency\"\nbase = 0.01",
        "kind = \"burst_loss\"\np_good_bad = 0.5\np_bad_good = 0.5\nloss_bad = 0.0",
    ] {
        let got = rows(&braking(&format!("[[attack.rule]]\n{rule}\n")));
        assert!(got == none, "{rule}: differs from no attack");
    }
    // And the same kinds with an effect do differ (the comparison can fail).
    for rule in [
        "kind = \"replay\"\nlag = 0.5\nwindows = [[0.3, 3.0]]",
        "kind = \"fdi\"\nbias = [0.5, 0.0, 0.0]\nwindows = [[0.3, 3.0]]",
    ] {
        let got = rows(&braking(&format!("[[attack.rule]]\n{rule}\n")));
        assert!(got != none, "{rule}: no effect");
    }
}

/// Mode flags of every row.
fn modes(scn: &Scenario) -> Vec<u8> {
    let t = simulate_trajectory(scn).unwrap_or_else(|e| panic!("{e}"));
    t.rows.iter().map(|r| r.mode).collect()
}

#[test]
fn delay_below_the_freshness_limit_never_activates_a_strategy() {
    // stale_after = 3 at 100 Hz: a packet may be 3 steps old. 0.03 s arrives by step k + 3.
    let below = braking(
        "[[attack.rule]]\nkind = \"delay\"\ndelay = 0.02\njitter = 0.01\nwindows = [[0.3, 3.0]]\n",
    );
    assert!(modes(&below).iter().all(|&m| m == 0));
    assert!(
        rows(&below) != rows(&braking("")),
        "aged data changes the loop"
    );
    let above =
        braking("[[attack.rule]]\nkind = \"delay\"\ndelay = 0.05\nwindows = [[0.3, 3.0]]\n");
    let m = modes(&above);
    assert!(
        m.iter().filter(|&&x| x == 1).count() > 3 * 200,
        "strategies active in the window"
    );
}

#[test]
fn seeded_kinds_reproduce_and_seeds_matter() {
    let rule = |seed: u64| {
        braking(&format!(
            "[[attack.rule]]\nkind = \"delay\"\ndelay = 0.0\njitter = 0.08\nwindows = [[0.3, 3.0]]\nseed = {seed}\n\
             [[attack.rule]]\nkind = \"burst_loss\"\np_good_bad = 0.2\np_bad_good = 0.3\nseed = {seed}\n"
        ))
    };
    assert!(rows(&rule(4)) == rows(&rule(4)));
    assert!(rows(&rule(4)) != rows(&rule(5)));
}

#[test]
fn analyze_refuses_uncovered_rules_naming_them_and_accepts_neutral_delay() {
    let base = "[controller]\nstrategy = \"zero\"\n";
    let ok = platoon3(&format!(
        "{base}[[attack.rule]]\nkind = \"delay\"\ndelay = 0.06\njitter = 0.04\n{WINDOW}"
    ));
    assert_eq!(check_supported(&ok), Ok(()));
    for (i, rule) in [
        "kind = \"delay\"\ndelay = 0.15\n",
        "kind = \"replay\"\nlag = 0.2\n",
        "kind = \"queue\"\n",
        "kind = \"fdi\"\nbias = [1.0, 0.0, 0.0]\n",
        "kind = \"dos\"\n",
    ]
    .iter()
    .enumerate()
    {
        let scn = platoon3(&format!(
            "{base}[[attack.rule]]\nkind = \"latency\"\nbase = 0.0\n[[attack.rule]]\n{rule}{WINDOW}"
        ));
        match check_supported(&scn) {
            Err(e @ ModesError::Rule { rule: 1, .. }) => {
                assert!(e.to_string().contains("attack.rule[1]"), "{e}")
            }
            other => panic!("case {i}: {other:?}"),
        }
    }
}

#[test]
fn rule_keys_are_dotted_override_keys() {
    use platoon_emu::config::{parse_scenario_file, validate, Overrides};
    use platoon_emu::core::RuleAction;
    let text = "[scenario]\nduration = 1.0\n[platoon]\nfollowers = 2\ngap = 5.0\n\
                [[attack.rule]]\nkind = \"dos\"\nwindows = [[0.1, 0.2]]\n\
                [[attack.rule]]\nkind = \"delay\"\ndelay = 0.05\nwindows = [[0.1, 0.5]]\n";
    let raw = parse_scenario_file(text, "t.toml").unwrap_or_else(|e| panic!("{e}"));
    let mut set = Overrides::default();
    for (k, v) in [
        ("attack.rule[1].delay", toml::Value::Float(0.3)),
        ("attack.rule[1].windows[0][1]", toml::Value::Float(0.8)),
    ] {
        set.set(k, v).unwrap_or_else(|e| panic!("{e}"));
    }
    let raw = set.apply(&raw).unwrap_or_else(|e| panic!("{e}"));
    let scn = validate(&raw, "t.toml").unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(scn.rules.len(), 2);
    assert!(matches!(scn.rules[1].action, RuleAction::Delay { delay, .. } if delay == 0.3));
    assert_eq!(scn.rules[1].schedule.windows[0].end, 0.8);
    // A bad value set this way is reported under the rule's key.
    let mut bad = Overrides::default();
    bad.set("attack.rule[1].delay", toml::Value::Float(-1.0))
        .unwrap_or_else(|e| panic!("{e}"));
    let raw = bad.apply(&raw).unwrap_or_else(|e| panic!("{e}"));
    let err = validate(&raw, "t.toml")
        .map(|_| ())
        .err()
        .map(|e| e.to_string());
    assert!(err.is_some_and(|e| e.contains("attack.rule[1].delay")));
}
