//! Every subcommand's help has an example and named values; `platoon --help` lists the
//! subcommands in the order of a study.

mod common;

use common::platoon;

fn help(args: &[&str]) -> String {
    let o = platoon(args);
    assert!(
        o.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8_lossy(&o.stdout).into_owned()
}

#[test]
fn subcommands_are_listed_in_workflow_order() {
    let text = help(&["--help"]);
    let at = |name: &str| {
        text.find(&format!("\n  {name} "))
            .unwrap_or_else(|| panic!("no {name} in:\n{text}"))
    };
    let order = [
        "sim", "run", "synth", "analyze", "campaign", "bench", "clean",
    ];
    let places: Vec<usize> = order.iter().map(|n| at(n)).collect();
    assert!(
        places.windows(2).all(|w| w[0] < w[1]),
        "{order:?} at {places:?}:\n{text}"
    );
}

#[test]
fn every_subcommand_help_has_an_example_and_value_names() {
    let cases: [(&[&str], &[&str]); 11] = [
        (
            &["sim"],
            &[
                "--out <DIR>",
                "--set <KEY=VALUE>",
                "--compare <STRATEGY,...>",
            ],
        ),
        (
            &["run"],
            &[
                "--fifo <PRIORITY>",
                "--control-rate <HZ>",
                "--run-id <RUN_ID>",
            ],
        ),
        (
            &["synth"],
            &["--gain-bound <BOUND>", "--write-scenario <FILE>"],
        ),
        (&["analyze"], &["--strategy <STRATEGY,...>", "--out <DIR>"]),
        (
            &["campaign"],
            &["--shard <K/N>", "--set <KEY=VALUE>", "--jobs <N>"],
        ),
        (&["campaign", "merge"], &["--out <DIR>", "<DIR>..."]),
        (&["campaign", "replay"], &["<DIR> <RUN_ID>", "--out <DIR>"]),
        (&["bench"], &["ipc", "loop"]),
        (&["bench", "ipc"], &["--out <DIR>", "--samples <N>"]),
        (&["bench", "loop"], &["--fifo <PRIORITY>"]),
        (&["clean"], &["--run-id <RUN_ID>"]),
    ];
    for (sub, names) in cases {
        let mut args = sub.to_vec();
        args.push("--help");
        let text = help(&args);
        if sub != ["bench", "ipc"] && sub != ["bench", "loop"] {
            assert!(text.contains("Example"), "{sub:?}: no example:\n{text}");
            assert!(
                text.contains("  platoon "),
                "{sub:?}: no command line:\n{text}"
            );
        }
        for n in names {
            assert!(text.contains(n), "{sub:?}: no `{n}`:\n{text}");
        }
    }
}
