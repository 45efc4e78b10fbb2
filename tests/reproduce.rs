//! `flexjoint reproduce`: every figure and the table are written, the table holds the metrics
//! `flexjoint simulate` computes for the same case, and the table committed in docs/figures is
//! what the current code writes.

mod support;
use serde_json::Value;
use support::*;

const FIGURES: [&str; 7] = [
    "fig3_q31_bode",
    "fig5_step_pd",
    "fig6_step_pd_dob",
    "step_pd_dob_ff",
    "fig7_tracking_pd",
    "fig8_tracking_pd_dob",
    "tracking_pd_dob_ff",
];

/// The cells of the metrics row of `case`/`mode` in the section `## name` of the table.
fn row<'a>(table: &'a str, name: &str, case: &str, mode: &str) -> Vec<&'a str> {
    let section = table.split(&format!("## {name}\n")).nth(1).unwrap_or_else(|| panic!("no section {name}"));
    let line = section
        .lines()
        .find(|l| l.starts_with(&format!("| {case} | {mode} |")))
        .unwrap_or_else(|| panic!("no row {case} {mode} in {name}"));
    line.split('|').map(str::trim).filter(|c| !c.is_empty()).collect()
}

#[test]
fn reproduce_writes_every_figure_and_the_metrics_of_simulate() {
    let inst = TestInstance::new("repro");
    let out = inst.path("out");
    let o = flexjoint(&["reproduce", "--out", &out]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for name in ["paper", "sea"] {
        for f in FIGURES {
            let (w, h) = png_size(&format!("{out}/{name}/{f}.png"));
            assert_eq!(w, 900, "{name}/{f}");
            // Fig. 3 has two panels, the run figures four.
            assert_eq!(h, 40 + if f.starts_with("fig3") { 2 } else { 4 } * 320, "{name}/{f}");
        }
    }
    let table = std::fs::read_to_string(format!("{out}/metrics.md")).unwrap();
    // The table's numbers are simulate's (4 decimals), for both configs.
    for (name, config) in [("paper", None), ("sea", Some("config/sea.toml"))] {
        for (case, mode) in [("step", "pd+dob"), ("tracking", "pd")] {
            let mut args = vec!["simulate", "--scenario", case, "--mode", mode, "--json"];
            if let Some(c) = config {
                args.extend(["--config", c]);
            }
            let s: Value = serde_json::from_slice(&flexjoint(&args).stdout).unwrap();
            let cells = row(&table, name, case, mode);
            for (i, key) in [(2, "rms_e"), (3, "max_abs_e"), (5, "tone_amp"), (6, "rms_tau_m")] {
                assert_eq!(cells[i], format!("{:.4}", s[key].as_f64().unwrap()), "{name} {case} {mode} {key}");
            }
        }
    }
    // The loop margins are analyze's.
    let a: Value = serde_json::from_slice(&flexjoint(&["analyze", "--json"]).stdout).unwrap();
    let dm = format!("{:.0}", a["joints"][0]["modes"][1]["delay_margin_us"].as_f64().unwrap());
    let paper = table.split("## sea").next().unwrap();
    assert!(paper.lines().any(|l| l.starts_with("| pd+dob | stable |") && l.contains(&format!("| {dm} |"))), "{paper}");
    // docs/REPRODUCTION.md quotes docs/figures/metrics.md: it must be the current code's output
    // (regenerate with `flexjoint reproduce --out docs/figures`).
    let committed = std::fs::read_to_string("docs/figures/metrics.md").unwrap();
    assert!(
        committed == table,
        "docs/figures/metrics.md is stale: run `cargo run --release -- reproduce --out docs/figures`"
    );
}

#[test]
fn reproduce_refuses_bad_configs_and_clashing_names() {
    let inst = TestInstance::new("reprobad");
    let bad = inst.path("bad.toml");
    std::fs::write(&bad, "[controller]\nkp = -1.0\n").unwrap();
    let o = flexjoint(&["reproduce", "--config", &bad, "--out", &inst.path("o")]);
    assert_eq!(o.status.code(), Some(2), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(String::from_utf8_lossy(&o.stderr).contains("controller.kp"));
    let o = flexjoint(&[
        "reproduce",
        "--config",
        "config/sea.toml",
        "--config",
        "config/sea.toml",
        "--out",
        &inst.path("o"),
    ]);
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("two configs named \"sea\""));
    // A case that diverges still gets its figure and row, and the exit code says so.
    let wild = inst.path("wild.toml");
    std::fs::write(&wild, "[plant]\nlink_angle_limit_rad = 0.001\n").unwrap();
    let o = flexjoint(&["reproduce", "--config", &wild, "--out", &inst.path("w"), "--duration", "2"]);
    assert_eq!(o.status.code(), Some(1), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(String::from_utf8_lossy(&o.stderr).contains("safety stop"));
    let table = std::fs::read_to_string(inst.path("w/metrics.md")).unwrap();
    assert!(table.contains("SAFETY STOP"), "{table}");
    assert!(std::path::Path::new(&inst.path("w/wild/fig5_step_pd.png")).exists());
}
