//! Campaigns beyond one machine: the shard commands of deploy/slurm/campaign.sbatch and of
//! deploy/k8s/campaign-job.yaml, run as separate processes in parallel, merge to the
//! unsharded campaign row for row.

mod common;

use common::{ok, platoon, repo};
use std::path::{Path, PathBuf};
use std::process::{Child, Command};

/// A scratch folder removed when dropped.
struct TempDir(PathBuf);
impl TempDir {
    fn new(tag: &str) -> Self {
        let p = std::env::temp_dir().join(format!("platoon-shards-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&p);
        std::fs::create_dir_all(&p).unwrap_or_else(|e| panic!("{e}"));
        Self(p)
    }
}
impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// 2 strategies x 3 fractions x 2 frequencies x 2 repeats = 24 runs of 20 s.
fn campaign(dir: &Path) -> PathBuf {
    let text = format!(
        r#"base = "{}"
[campaign]
repeats = 2
seed = 11
[outcome]
window = 2.0
[set.scenario]
duration = 20.0
[set.attack]
windows = []
generator = "random"
[[axis]]
key = "controller.strategy"
values = ["zero", "observer"]
[[axis]]
key = "attack.fraction"
values = [0.1, 0.4, 0.7]
[[axis]]
key = "attack.frequency"
values = [0.2, 0.5]
"#,
        repo("config/thesis_case2.toml").display()
    );
    let path = dir.join("campaign.toml");
    std::fs::write(&path, text).unwrap_or_else(|e| panic!("{e}"));
    path
}

/// The folder of the platoon binary, first on PATH (the deploy files call `platoon`).
fn path_with_platoon() -> String {
    let bin = Path::new(env!("CARGO_BIN_EXE_platoon"));
    let dir = bin.parent().map(Path::to_path_buf).unwrap_or_default();
    format!(
        "{}:{}",
        dir.display(),
        std::env::var("PATH").unwrap_or_default()
    )
}

fn wait_all(children: Vec<Child>) {
    for mut c in children {
        let status = c.wait().unwrap_or_else(|e| panic!("{e}"));
        assert!(status.success(), "a shard failed: {status}");
    }
}

fn text(p: &Path) -> String {
    std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

/// The unsharded campaign's results.csv.
fn unsharded(dir: &Path, file: &Path) -> String {
    let whole = dir.join("whole");
    ok(&platoon(&[
        "campaign",
        &file.display().to_string(),
        "--out",
        &whole.display().to_string(),
    ]));
    text(&whole.join("results.csv"))
}

#[test]
fn slurm_array_tasks_in_parallel_merge_to_the_unsharded_campaign() {
    let tmp = TempDir::new("slurm");
    let file = campaign(&tmp.0);
    let out = tmp.0.join("out");
    let script = repo("deploy/slurm/campaign.sbatch");
    let n = 3;
    // What Slurm does for `sbatch --array=0-2`: one process per task, all at once.
    let tasks: Vec<Child> = (0..n)
        .map(|i| {
            Command::new("bash")
                .arg(&script)
                .arg(&file)
                .arg(&out)
                .env("PLATOON", env!("CARGO_BIN_EXE_platoon"))
                .env("SLURM_ARRAY_TASK_ID", i.to_string())
                .env("SLURM_ARRAY_TASK_MIN", "0")
                .env("SLURM_ARRAY_TASK_COUNT", n.to_string())
                .env("SLURM_CPUS_PER_TASK", "1")
                .stdout(std::process::Stdio::null())
                .spawn()
                .unwrap_or_else(|e| panic!("{e}"))
        })
        .collect();
    wait_all(tasks);
    for k in 1..=n {
        assert!(out.join(format!("shard-{k}-of-{n}/results.csv")).is_file());
    }
    // The dependent job.
    let merge = Command::new("bash")
        .arg(&script)
        .arg(&file)
        .arg(&out)
        .arg("merge")
        .env("PLATOON", env!("CARGO_BIN_EXE_platoon"))
        .output()
        .unwrap_or_else(|e| panic!("{e}"));
    ok(&merge);
    let merged = text(&out.join("merged/results.csv"));
    assert_eq!(merged.lines().count(), 25, "{merged}");
    assert_eq!(
        merged,
        unsharded(&tmp.0, &file),
        "merged shards differ from one run"
    );
    let a = common::json(&out.join("merged/summary.json"));
    assert_eq!(a["counts"]["runs"], 24);
}

/// The shell command of the shard container in deploy/k8s/campaign-job.yaml (a folded
/// `>-` block: its lines joined by spaces).
fn k8s_shard_command() -> String {
    let yaml = text(&repo("deploy/k8s/campaign-job.yaml"));
    let start = yaml
        .find("- >-")
        .unwrap_or_else(|| panic!("no `- >-` args block"));
    yaml[start + 4..]
        .lines()
        .skip(1)
        .take_while(|l| l.trim_start().len() < l.len() && !l.trim().ends_with(':'))
        .map(str::trim)
        .collect::<Vec<_>>()
        .join(" ")
}

#[test]
fn k8s_indexed_pods_in_parallel_merge_to_the_unsharded_campaign() {
    let tmp = TempDir::new("k8s");
    let file = campaign(&tmp.0);
    let results = tmp.0.join("results");
    std::fs::create_dir_all(&results).unwrap_or_else(|e| panic!("{e}"));
    let command = k8s_shard_command()
        .replace("/campaign/campaign.toml", &file.display().to_string())
        .replace("/results", &results.display().to_string());
    assert!(command.contains("--shard"), "{command}");
    let n = 3;
    let pods: Vec<Child> = (0..n)
        .map(|i| {
            Command::new("sh")
                .args(["-c", &command])
                .env("PATH", path_with_platoon())
                .env("JOB_COMPLETION_INDEX", i.to_string())
                .env("SHARDS", n.to_string())
                .stdout(std::process::Stdio::null())
                .spawn()
                .unwrap_or_else(|e| panic!("{e}"))
        })
        .collect();
    wait_all(pods);
    let shards: Vec<String> = (1..=n)
        .map(|k| {
            results
                .join(format!("shard-{k}-of-{n}"))
                .display()
                .to_string()
        })
        .collect();
    let merged = tmp.0.join("merged");
    let mut args = vec!["campaign", "merge"];
    args.extend(shards.iter().map(String::as_str));
    let m = merged.display().to_string();
    args.extend(["--out", &m]);
    ok(&platoon(&args));
    assert_eq!(
        text(&merged.join("results.csv")),
        unsharded(&tmp.0, &file),
        "merged pods differ from one run"
    );
}
