//! A run's optimizer and lift-test settings are pinned by its ledger: a new run records every
//! field, a resumed run keeps what it recorded (whatever this build's defaults are) and says where
//! that differs from them, given settings that differ are refused with the keys that differ, and a
//! ledger that recorded none (an older hugs) or recorded what this build cannot read is refused.
//! A hand config file is pinned by its text. Setting a run up also sweeps the half-written files
//! of writers that are gone.

use std::path::Path;

use hugs_coordinator::ledger::Ledger;
use hugs_coordinator::setup::{PreparedRun, RunSettings, prepare};
use hugs_scene::{CatalogOptions, ObjectSource};
use hugs_schemas::{ContactMode, PriorMethod};
use hugs_sim::SimConfig;

fn settings(dir: &Path, optim: Option<&str>, sim: Option<&str>) -> RunSettings {
    let catalog = dir.join("scenes.parquet");
    if !catalog.exists() {
        let mut opts = CatalogOptions::new(dir.join("objects"));
        opts.max_poses = 1;
        let source: ObjectSource = "builtin:1".parse().expect("source");
        let built = hugs_scene::build_catalog(&source, &opts).expect("catalog");
        hugs_dataset::write_catalog(&built.scenes, &catalog).expect("write catalog");
    }
    RunSettings {
        run_id: "settings".into(),
        catalog,
        out: dir.join("run"),
        job_size: 4,
        max_scenes: Some(8),
        hand: "shadow".into(),
        modes: vec![ContactMode::SingleThree],
        budget: 2,
        seed: 1,
        prior: PriorMethod::HeurMulti,
        prior_rules: None,
        prior_threshold: 0.1,
        prior_model: None,
        optim_config: optim.map(str::to_string),
        sim_config: sim.map(str::to_string),
        ledger: None,
        store: None,
    }
}

fn sim_of(run: &PreparedRun) -> SimConfig {
    toml::from_str(run.info.sim_config.as_deref().expect("sim settings sent")).expect("parses")
}

fn error(r: anyhow::Result<PreparedRun>) -> String {
    match r {
        Ok(_) => panic!("expected a refusal"),
        Err(e) => format!("{e:#}"),
    }
}

#[test]
fn a_new_run_records_every_field_and_a_resume_keeps_them() {
    let dir = tempfile::tempdir().expect("tempdir");
    // Started with settings other than this build's defaults (as an older build's defaults are).
    let first = prepare(&settings(dir.path(), None, Some("solver_tolerance = 1e-8"))).expect("new run");
    assert!(first.notes.is_empty(), "{:?}", first.notes);
    let sim = sim_of(&first);
    assert_eq!(sim.solver_tolerance, 1e-8);
    assert_eq!(sim.lift_height, SimConfig::default().lift_height);
    let text = first.info.sim_config.clone().expect("text");
    assert!(text.contains("lift_height"), "every field written out:\n{text}");
    let optim = first.info.optim_config.clone().expect("optimizer settings sent");
    assert!(optim.contains("iterations"), "{optim}");
    let recorded =
        Ledger::recorded_settings(&dir.path().join("run/ledger.sqlite")).expect("read").expect("a ledger");
    assert_eq!(recorded.get("sim"), Some(&text));
    assert_eq!(recorded.get("optim"), Some(&optim));
    drop(first);

    // Resumed without the flag: the run keeps its recorded settings and says where they differ.
    let again = prepare(&settings(dir.path(), None, None)).expect("resume");
    assert_eq!(sim_of(&again).solver_tolerance, 1e-8);
    assert_eq!(again.info.sim_config.as_deref(), Some(text.as_str()));
    assert_eq!(again.notes.len(), 1, "{:?}", again.notes);
    assert!(
        again.notes[0].contains("lift-test") && again.notes[0].contains("solver_tolerance"),
        "{}",
        again.notes[0]
    );
    drop(again);

    // The same settings written differently are the same settings.
    let same = prepare(&settings(dir.path(), None, Some("# tighter\nsolver_tolerance = 0.00000001\n")))
        .expect("equivalent text resumes");
    assert_eq!(sim_of(&same).solver_tolerance, 1e-8);
    drop(same);

    // Other settings are refused, naming the key and both values; the ledger is left alone.
    let e = error(prepare(&settings(dir.path(), Some("iterations = 7"), None)));
    assert!(e.contains("--optim-config") && e.contains("iterations: 300 / 7"), "{e}");
    let e = error(prepare(&settings(dir.path(), None, Some("solver_tolerance = 1e-4"))));
    assert!(e.contains("--sim-config") && e.contains("solver_tolerance"), "{e}");
    let after =
        Ledger::recorded_settings(&dir.path().join("run/ledger.sqlite")).expect("read").expect("a ledger");
    assert_eq!(after, recorded);
}

#[test]
fn a_run_with_this_builds_defaults_resumes_without_a_note() {
    let dir = tempfile::tempdir().expect("tempdir");
    let first = prepare(&settings(dir.path(), None, None)).expect("new run");
    assert_eq!(sim_of(&first), SimConfig::default());
    drop(first);
    let again = prepare(&settings(dir.path(), None, None)).expect("resume");
    assert!(again.notes.is_empty(), "{:?}", again.notes);
}

#[test]
fn a_run_recorded_before_a_key_existed_resumes_with_what_it_ran_and_a_file_without_it_means_the_default() {
    let dir = tempfile::tempdir().expect("tempdir");
    let s = settings(dir.path(), None, None);
    let fresh = prepare(&s).expect("new run");
    let jobs = fresh.jobs.clone();
    let optim = fresh.info.optim_config.clone().expect("optimizer settings");
    let full = fresh.info.sim_config.clone().expect("lift-test settings");
    drop(fresh);
    // The ledger of a build before `solver_own_warm_start` and `fc.solver` (a key inside the
    // optimizer's `[fc]` table): every other field recorded.
    let legacy: String =
        full.lines().filter(|l| !l.starts_with("solver_own_warm_start")).map(|l| format!("{l}\n")).collect();
    assert_ne!(legacy, full);
    let full_optim = optim;
    let optim: String =
        full_optim.lines().filter(|l| !l.starts_with("solver = ")).map(|l| format!("{l}\n")).collect();
    assert_ne!(optim, full_optim);
    std::fs::remove_dir_all(&s.out).expect("clear");
    std::fs::create_dir_all(&s.out).expect("mkdir");
    let hash = hugs_coordinator::setup::config_hash(&s, &jobs, &optim, &legacy, None, None).expect("hash");
    drop(
        Ledger::open_with_settings(
            &s.out.join("ledger.sqlite"),
            &s.run_id,
            &hash,
            &jobs,
            &[("optim", &optim), ("sim", &legacy)],
        )
        .expect("legacy ledger"),
    );
    let resumed = prepare(&s).expect("the legacy run resumes");
    let sim = sim_of(&resumed);
    assert!(!sim.solver_own_warm_start, "it ran with mj_step and keeps it");
    assert_eq!(sim, SimConfig { solver_own_warm_start: false, ..SimConfig::default() });
    assert!(resumed.notes.iter().any(|n| n.contains("solver_own_warm_start")), "{:?}", resumed.notes);
    let optim_sent: hugs_optim::OptimConfig =
        toml::from_str(resumed.info.optim_config.as_deref().expect("optimizer settings sent"))
            .expect("parses");
    assert_eq!(optim_sent.fc.solver, hugs_optim::FcSolver::Clarabel, "it solved with clarabel and keeps it");
    assert!(resumed.notes.iter().any(|n| n.contains("solver")), "{:?}", resumed.notes);
    drop(resumed);
    let recorded = Ledger::recorded_settings(&s.out.join("ledger.sqlite")).expect("read").expect("a ledger");
    assert_eq!(recorded.get("sim"), Some(&legacy), "the ledger keeps what it recorded");

    // A new run given a file without the key: the key's default.
    let other = tempfile::tempdir().expect("tempdir");
    let new = prepare(&settings(other.path(), None, Some("noslip_iterations = 2"))).expect("new run");
    assert!(sim_of(&new).solver_own_warm_start);
}

#[test]
fn a_ledger_without_recorded_settings_or_with_unreadable_ones_is_refused() {
    // An older hugs: the jobs and the hash, no settings.
    let dir = tempfile::tempdir().expect("tempdir");
    let s = settings(dir.path(), None, None);
    let fresh = prepare(&s).expect("new run");
    let jobs = fresh.jobs.clone();
    drop(fresh);
    std::fs::remove_dir_all(&s.out).expect("clear");
    std::fs::create_dir_all(&s.out).expect("mkdir");
    drop(
        Ledger::open(&s.out.join("ledger.sqlite"), &s.run_id, "0123456789abcdef", &jobs).expect("old ledger"),
    );
    let e = error(prepare(&s));
    assert!(e.contains("older hugs") && e.contains("settings"), "{e}");

    // Recorded by a newer build, with a field this one does not know.
    std::fs::remove_dir_all(&s.out).expect("clear");
    std::fs::create_dir_all(&s.out).expect("mkdir");
    let optim = toml::to_string(&hugs_optim::OptimConfig::default()).expect("toml");
    drop(
        Ledger::open_with_settings(
            &s.out.join("ledger.sqlite"),
            &s.run_id,
            "0123456789abcdef",
            &jobs,
            &[("optim", &optim), ("sim", "grip_magic = 3\n")],
        )
        .expect("newer ledger"),
    );
    let e = error(prepare(&s));
    assert!(e.contains("lift-test settings recorded with this run do not parse"), "{e}");
    assert!(e.contains("grip_magic"), "the cause is named: {e}");
}

#[test]
fn half_written_files_of_gone_writers_are_removed_and_others_kept() {
    use std::time::{Duration, SystemTime};
    let dir = tempfile::tempdir().expect("tempdir");
    let s = settings(dir.path(), None, None);
    let grasps = s.out.join("grasps");
    std::fs::create_dir_all(&grasps).expect("mkdir");
    let old = SystemTime::now() - Duration::from_secs(3600);
    let write = |name: &str, when: Option<SystemTime>| {
        let p = grasps.join(name);
        std::fs::write(&p, b"PAR1 half").expect("write");
        if let Some(t) = when {
            std::fs::File::options().write(true).open(&p).expect("open").set_modified(t).expect("mtime");
        }
        p
    };
    let stale = write(".part-job-000000.parquet.tmp-17-99", Some(old));
    let legacy = write("part-job-000001.parquet.tmp-17", Some(old));
    let busy = write(".part-job-000002.parquet.tmp-18-5", None);
    let shard = write("part-job-000003.parquet", Some(old));
    let run = prepare(&s).expect("prepare");
    assert!(!stale.exists() && !legacy.exists(), "stale temporaries removed");
    assert!(busy.exists(), "a temporary a writer may still be writing stays");
    assert!(shard.exists(), "a published shard is not a temporary");
    assert!(run.notes.iter().any(|n| n.contains("removed 2 half-written")), "{:?}", run.notes);
    // The name writers use is one the sweep recognises, hidden from readers of the directory.
    let tmp = hugs_schemas::temporary_path(&grasps.join("part-job-000004.parquet"));
    let name = tmp.file_name().expect("name").to_string_lossy().into_owned();
    assert!(name.starts_with(".part-job-000004.parquet.tmp-"), "{name}");
    assert!(hugs_schemas::is_temporary_name(&name));
    assert!(!hugs_schemas::is_temporary_name("part-job-000004.parquet"));
}

#[test]
fn a_hand_config_edited_after_the_start_is_refused_on_resume() {
    let dir = tempfile::tempdir().expect("tempdir");
    let hand = dir.path().join("my-hand.toml");
    std::fs::write(&hand, "# a custom hand\nname = \"mine\"\n").expect("write");
    let mut s = settings(dir.path(), None, None);
    s.hand = hand.display().to_string();
    drop(prepare(&s).expect("new run"));
    drop(prepare(&s).expect("the same file resumes"));
    std::fs::write(&hand, "# a custom hand\nname = \"mine\"\nfriction = 2.0\n").expect("edit");
    let e = error(prepare(&s));
    assert!(e.contains("my-hand.toml") && e.contains("changed since this run started"), "{e}");
    std::fs::write(&hand, "# a custom hand\nname = \"mine\"\n").expect("restore");
    drop(prepare(&s).expect("the original file resumes again"));
}

#[test]
fn an_out_of_range_back_off_of_given_wrists_is_refused_with_its_range() {
    let dir = tempfile::tempdir().expect("tempdir");
    for bad in ["2.0", "-0.01", "nan"] {
        let e = error(prepare(&settings(dir.path(), Some(&format!("[init]\ngiven_backoff = {bad}")), None)));
        assert!(
            e.contains("--optim-config") && e.contains("given_backoff must be between 0 and 0.5 m"),
            "{e}"
        );
    }
    let ok =
        prepare(&settings(dir.path(), Some("[init]\ngiven_backoff = 0.0"), None)).expect("0 turns it off");
    assert!(ok.info.optim_config.as_deref().is_some_and(|t| t.contains("given_backoff = 0.0")));
}

#[test]
fn a_ledger_kept_elsewhere_is_named_by_the_run_directory_and_a_resume_without_it_is_refused() {
    let dir = tempfile::tempdir().expect("tempdir");
    let own = dir.path().join("coordinator-disk/r1.sqlite");
    let s = RunSettings { ledger: Some(own.clone()), ..settings(dir.path(), None, None) };
    let run = prepare(&s).expect("a fresh run with its ledger elsewhere");
    drop(run);
    assert!(own.is_file(), "the ledger is where --ledger says");
    assert!(!s.out.join("ledger.sqlite").exists(), "no second ledger in the run directory");
    // Without --ledger, or with another one, the run directory says where its ledger is.
    let e = error(prepare(&RunSettings { ledger: None, ..s.clone() }));
    assert!(e.contains("give --ledger") && e.contains("r1.sqlite"), "{e}");
    let other = dir.path().join("other.sqlite");
    let e = error(prepare(&RunSettings { ledger: Some(other.clone()), ..s.clone() }));
    assert!(e.contains("not") && e.contains("other.sqlite"), "{e}");
    assert!(!other.exists(), "a refused --ledger made a file");
    // With the same one, the run resumes.
    let again = prepare(&s).expect("resume");
    assert!(matches!(again.opened, hugs_coordinator::ledger::Opened::Resumed { .. }), "{:?}", again.opened);
    // A run directory that holds its own ledger refuses to have it moved by a flag.
    let dir2 = tempfile::tempdir().expect("tempdir");
    let plain = settings(dir2.path(), None, None);
    drop(prepare(&plain).expect("fresh"));
    let e = error(prepare(&RunSettings { ledger: Some(dir2.path().join("moved.sqlite")), ..plain }));
    assert!(e.contains("already holds this run's ledger"), "{e}");
}
