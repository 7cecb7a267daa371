//! Setting a run up: scenes → jobs → ledger, the check of committed shards on resume, and the run
//! description workers fetch. Shared by `hugs coordinator` and `hugs run`.

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use hugs_schemas::{ContactMode, Job, PriorMethod, RunInfo};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::ledger::{Ledger, Opened};
use hugs_dataset::sha256_file;

/// Everything that determines a run's dataset (written to `<out>/run.toml`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunSettings {
    /// Run id.
    pub run_id: String,
    /// Scene catalog.
    pub catalog: PathBuf,
    /// Run directory.
    pub out: PathBuf,
    /// Scenes per job.
    pub job_size: usize,
    /// At most this many scenes of the catalog (in catalog order).
    pub max_scenes: Option<usize>,
    /// Hand family or hand config file.
    pub hand: String,
    /// Contact modes.
    pub modes: Vec<ContactMode>,
    /// Attempts per scene.
    pub budget: u32,
    /// Run seed.
    pub seed: u64,
    /// Prior method.
    pub prior: PriorMethod,
    /// Scale rules for Heur-Single / Heur-Multi (JSON text of `hugs prior fit`).
    pub prior_rules: Option<String>,
    /// Heur-Multi's share threshold.
    pub prior_threshold: f64,
    /// The trained prior of `hugs` / `hugs-single` / `hugs-modes` (a directory written by `hugs
    /// prior train`).
    #[serde(default)]
    pub prior_model: Option<PathBuf>,
    /// Optimizer settings (TOML text).
    pub optim_config: Option<String>,
    /// Lift-test settings (TOML text).
    pub sim_config: Option<String>,
    /// The ledger, when not `<out>/ledger.sqlite` (e.g. on a disk of the coordinator's own while
    /// the run directory is on a network file system).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ledger: Option<PathBuf>,
    /// The bucket the run's files live in (`s3://bucket/prefix`); `out` is then the run's local
    /// directory on the coordinator's host (its ledger, the catalog it reads, the statistics
    /// before they are uploaded).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub store: Option<String>,
}

/// The file in a run directory that names its ledger when the ledger lives elsewhere.
pub const LEDGER_LOCATION: &str = "ledger.location";

/// The run's ledger: `s.ledger`, or `<out>/ledger.sqlite`. A run directory whose ledger lives
/// elsewhere says where (`ledger.location`), so that a resume without the same `--ledger` is
/// refused instead of starting the run again in a new ledger.
fn ledger_path(s: &RunSettings) -> anyhow::Result<PathBuf> {
    let default = s.out.join("ledger.sqlite");
    let marker = s.out.join(LEDGER_LOCATION);
    let recorded = match std::fs::read_to_string(&marker) {
        Ok(text) => Some(PathBuf::from(text.trim())),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => None,
        Err(e) => return Err(e).with_context(|| format!("reading {}", marker.display())),
    };
    match (&s.ledger, recorded) {
        (None, None) => Ok(default),
        (None, Some(at)) => bail!(
            "the ledger of the run in {} is {} ({} says so): give --ledger {}",
            s.out.display(),
            at.display(),
            marker.display(),
            at.display()
        ),
        (Some(given), recorded) => {
            let given =
                std::path::absolute(given).with_context(|| format!("--ledger {}", given.display()))?;
            if let Some(at) = recorded {
                if at != given {
                    bail!(
                        "the ledger of the run in {} is {}, not {}: give --ledger {}",
                        s.out.display(),
                        at.display(),
                        given.display(),
                        at.display()
                    );
                }
            } else if default.exists() {
                bail!(
                    "{} already holds this run's ledger: leave out --ledger, or move that file to {} first",
                    s.out.display(),
                    given.display()
                );
            } else {
                std::fs::create_dir_all(&s.out).with_context(|| format!("creating {}", s.out.display()))?;
                std::fs::write(&marker, format!("{}\n", given.display()))
                    .with_context(|| format!("writing {}", marker.display()))?;
            }
            if let Some(dir) = given.parent() {
                std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
            }
            Ok(given)
        }
    }
}

/// A run ready to serve.
pub struct PreparedRun {
    /// The ledger.
    pub ledger: Ledger,
    /// How it was opened.
    pub opened: Opened,
    /// What workers are told.
    pub info: RunInfo,
    /// Jobs of the run.
    pub jobs: Vec<Job>,
    /// What the control plane checks commits against (the run directory, the jobs, the scenes'
    /// scales and the optimizer's thresholds).
    pub check: std::sync::Arc<crate::verify::ShardCheck>,
    /// Committed jobs whose shard was missing or changed and that go back in the queue.
    pub redone: Vec<String>,
    /// What the user should know about the settings (a resumed run that keeps settings other
    /// than this build's defaults).
    pub notes: Vec<String>,
}

/// The canonical absolute path of an existing file or directory.
pub fn absolute(p: &Path) -> anyhow::Result<PathBuf> {
    std::fs::canonicalize(p).with_context(|| format!("{} does not exist", p.display()))
}

/// Reads the catalog, cuts it into jobs, opens (or resumes) the ledger in `<out>/ledger.sqlite`
/// and requeues committed jobs whose shard is missing or no longer what was committed.
pub fn prepare(s: &RunSettings) -> anyhow::Result<PreparedRun> {
    hugs_control::check_run_id(&s.run_id).map_err(anyhow::Error::msg)?;
    anyhow::ensure!(s.job_size > 0, "--job-size must be at least 1");
    anyhow::ensure!(
        s.job_size <= hugs_schemas::MAX_SCENES_PER_JOB,
        "--job-size {} is larger than a worker takes ({})",
        s.job_size,
        hugs_schemas::MAX_SCENES_PER_JOB
    );
    anyhow::ensure!(s.budget > 0, "--budget must be at least 1");
    anyhow::ensure!(!s.modes.is_empty(), "--modes names no mode");
    // A bucket that does not answer, or refuses these credentials, is said before anything else.
    let store = match &s.store {
        Some(url) => {
            let store = hugs_dataset::Store::open(url)?;
            store.check(true).context("checking the run's bucket (AWS_* settings)")?;
            Some(store)
        }
        None => None,
    };
    // A prior this build cannot run, or rules that do not parse, fail here, not on the workers.
    hugs_prior::Baseline::for_run(
        s.prior,
        s.prior_rules.as_deref(),
        "--prior-rules",
        s.prior_threshold,
        &s.modes,
    )?;
    let learned = match (&s.prior_model, s.prior.is_learned()) {
        (Some(dir), true) => {
            let p = hugs_prior::learned::LearnedPrior::load(dir)
                .with_context(|| format!("--prior-model {}", dir.display()))?;
            Some((dir.clone(), p.sidecar.weights_sha256))
        }
        (None, true) => bail!(
            "--prior {} needs --prior-model <dir> (a prior trained by `hugs prior train`)",
            s.prior.name()
        ),
        (Some(_), false) => {
            bail!("--prior-model is for --prior hugs, hugs-single or hugs-modes, not {}", s.prior.name())
        }
        (None, false) => None,
    };
    let mut scenes = hugs_dataset::read_catalog(&s.catalog)
        .with_context(|| format!("reading catalog {}", s.catalog.display()))?;
    if let Some(n) = s.max_scenes {
        scenes.truncate(n);
    }
    if scenes.is_empty() {
        bail!("{} has no scenes", s.catalog.display());
    }
    let jobs: Vec<Job> = scenes
        .chunks(s.job_size)
        .enumerate()
        .map(|(i, chunk)| Job {
            run_id: s.run_id.clone(),
            job_id: format!("job-{i:06}"),
            scene_ids: chunk.iter().map(|sc| sc.scene_id.clone()).collect(),
            hand: s.hand.clone(),
            modes: s.modes.clone(),
            budget_per_scene: s.budget,
            run_seed: s.seed,
        })
        .collect();
    let ledger_path = ledger_path(s)?;
    let mut notes = Vec::new();
    if let Some(store) = &store {
        notes.extend(crate::bucket::claim_ledger(store, &std::path::absolute(&ledger_path)?)?);
    }
    let recorded = Ledger::recorded_settings(&ledger_path)?;
    let (optim_config, optim_for_workers) = resolve::<hugs_optim::OptimConfig>(
        Component {
            name: OPTIM_SETTING,
            what: "optimizer",
            flag: "--optim-config",
            added: hugs_optim::OptimConfig::ADDED_KEYS,
        },
        s.optim_config.as_deref(),
        recorded.as_ref(),
        &mut notes,
    )?;
    let (sim_config, sim_for_workers) = resolve::<hugs_sim::SimConfig>(
        Component {
            name: SIM_SETTING,
            what: "lift-test",
            flag: "--sim-config",
            added: hugs_sim::SimConfig::ADDED_KEYS,
        },
        s.sim_config.as_deref(),
        recorded.as_ref(),
        &mut notes,
    )?;
    // Workers read a hand config file from its path, so its text is pinned with the run: an edit
    // between the start and a resume is refused, not mixed into the dataset.
    let hand_text = if s.hand.ends_with(".toml") {
        let text =
            std::fs::read_to_string(&s.hand).with_context(|| format!("reading hand config {}", s.hand))?;
        match recorded.as_ref().map(|r| r.get(HAND_SETTING)) {
            None => {}
            Some(Some(ran)) if *ran == text => {}
            Some(Some(_)) => bail!(
                "the hand config {} changed since this run started; resume with the file it started with, or choose another --out",
                s.hand
            ),
            Some(None) => bail!(
                "this run was started by a hugs that did not record the text of its hand config {}, so whether the file changed since cannot be told; finish it with that build, or choose another --out",
                s.hand
            ),
        }
        Some(text)
    } else {
        None
    };
    let config_hash = config_hash(
        s,
        &jobs,
        &optim_config,
        &sim_config,
        learned.as_ref().map(|(_, sha)| sha.as_str()),
        hand_text.as_deref(),
    )?;
    std::fs::create_dir_all(&s.out).with_context(|| format!("creating {}", s.out.display()))?;
    let mut recorded_now = vec![(OPTIM_SETTING, optim_config.as_str()), (SIM_SETTING, sim_config.as_str())];
    if let Some(text) = &hand_text {
        recorded_now.push((HAND_SETTING, text.as_str()));
    }
    let (mut ledger, opened) =
        Ledger::open_with_settings(&ledger_path, &s.run_id, &config_hash, &jobs, &recorded_now)?;
    let local_dirs: &[&str] = if store.is_some() { &["stats"] } else { &["grasps", "stats"] };
    for dir in local_dirs {
        let removed = remove_stale_temporaries(&s.out.join(dir), STALE_TEMPORARY)?;
        if removed > 0 {
            notes.push(format!(
                "removed {removed} half-written file(s) from {dir}/ (writers that stopped before their rename)"
            ));
        }
    }
    let mut redone = Vec::new();
    match &store {
        Some(store) => {
            for job in crate::bucket::changed_shards(store, &ledger.committed()?)? {
                ledger.reopen(&job)?;
                redone.push(job);
            }
        }
        None => {
            for job in ledger.committed()? {
                let path = s.out.join(&job.record.shard_path);
                let ok = sha256_file(&path).is_ok_and(|sha| sha == job.record.shard_sha256)
                    && hugs_dataset::inspect_grasps(&path).is_ok_and(|sum| sum.rows == job.record.rows);
                if !ok {
                    ledger.reopen(&job.job_id)?;
                    redone.push(job.job_id);
                }
            }
        }
    }
    // The prior travels with the run directory, as the catalog does (after the ledger accepted
    // the settings: a refused rerun leaves the run's copy alone).
    let prior_model = match &learned {
        Some((src, sha)) => Some((copy_prior(src, &s.out.join("prior"), sha)?, sha.clone())),
        None => None,
    };
    let hand = if s.hand.ends_with(".toml") {
        absolute(Path::new(&s.hand))?.display().to_string()
    } else {
        s.hand.clone()
    };
    // Workers of a bucket run read its files from the bucket, not from this host's paths.
    let (out_dir, catalog, prior_path) = match &store {
        Some(store) => {
            crate::bucket::publish(
                store,
                &s.catalog,
                &scenes,
                prior_model.as_ref().map(|(p, _)| p.as_path()),
                &s.out,
            )
            .with_context(|| format!("putting the run's catalog, meshes and prior into {}", store.url()))?;
            let prior = prior_model.as_ref().map(|_| store.url_of("prior"));
            (store.url().to_string(), store.url_of("scenes.parquet"), prior)
        }
        None => (
            absolute(&s.out)?.display().to_string(),
            absolute(&s.catalog)?.display().to_string(),
            prior_model.as_ref().map(|(p, _)| p.display().to_string()),
        ),
    };
    let info = RunInfo {
        run_id: s.run_id.clone(),
        out_dir,
        catalog,
        hand,
        modes: s.modes.clone(),
        budget_per_scene: s.budget,
        run_seed: s.seed,
        prior: s.prior,
        prior_rules: s.prior_rules.clone(),
        prior_threshold: s.prior_threshold,
        optim_config: Some(optim_for_workers),
        sim_config: Some(sim_for_workers),
        prior_model: prior_path,
        prior_model_sha256: prior_model.map(|(_, sha)| sha),
    };
    let optim: hugs_optim::OptimConfig = toml::from_str(info.optim_config.as_deref().unwrap_or_default())
        .context("parsing the run's optimizer settings")?;
    let scale = scenes.iter().map(|sc| (sc.scene_id.clone(), sc.half_diagonal)).collect();
    let check = crate::verify::ShardCheck::new(&s.out, &jobs, scale, optim.thresholds)
        .with_context(|| format!("resolving the run directory {}", s.out.display()))?
        .with_store(store);
    let check = std::sync::Arc::new(check);
    Ok(PreparedRun { ledger, opened, info, jobs, check, redone, notes })
}

/// The identity of a run's configuration, as its ledger records it: a hash of its jobs, its
/// prior (method, rules, threshold, learned weights), the recorded optimizer and lift-test
/// settings text and the text of a hand config file. A resume must give the same.
pub fn config_hash(
    s: &RunSettings,
    jobs: &[Job],
    optim_text: &str,
    sim_text: &str,
    learned_sha256: Option<&str>,
    hand_text: Option<&str>,
) -> anyhow::Result<String> {
    let mut h = Sha256::new();
    h.update(serde_json::to_vec(jobs)?);
    h.update(s.prior.name());
    h.update(s.prior_rules.as_deref().unwrap_or(""));
    h.update(s.prior_threshold.to_le_bytes());
    h.update(optim_text);
    h.update([0]);
    h.update(sim_text);
    if let Some(sha) = learned_sha256 {
        h.update([0]);
        h.update(sha.as_bytes());
    }
    if let Some(text) = hand_text {
        h.update([1]);
        h.update(text.as_bytes());
    }
    Ok(h.finalize().iter().take(8).map(|b| format!("{b:02x}")).collect())
}

/// A temporary output file untouched for this long belongs to a writer that is gone: writing a
/// shard takes well under a second, and its file's modification time moves while it is written.
pub const STALE_TEMPORARY: std::time::Duration = std::time::Duration::from_secs(600);

/// Removes the temporary files ([`hugs_schemas::is_temporary_name`]) in `dir` not modified for
/// `age` (a sink or statistics writer killed between create and rename leaves one); returns how
/// many. A missing directory has none. Younger ones may belong to a writer at work (a worker
/// that outlived a coordinator restart) and are left alone.
pub fn remove_stale_temporaries(dir: &Path, age: std::time::Duration) -> anyhow::Result<usize> {
    let entries = match std::fs::read_dir(dir) {
        Ok(e) => e,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(0),
        Err(e) => return Err(e).with_context(|| format!("listing {}", dir.display())),
    };
    let mut removed = 0;
    for entry in entries {
        let entry = entry.with_context(|| format!("listing {}", dir.display()))?;
        if !hugs_schemas::is_temporary_name(&entry.file_name().to_string_lossy()) {
            continue;
        }
        let stale =
            entry.metadata().and_then(|m| m.modified()).is_ok_and(|t| t.elapsed().is_ok_and(|e| e >= age));
        if stale {
            match std::fs::remove_file(entry.path()) {
                Ok(()) => removed += 1,
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
                Err(e) => return Err(e).with_context(|| format!("removing {}", entry.path().display())),
            }
        }
    }
    Ok(removed)
}

/// Ledger name of the optimizer settings.
const OPTIM_SETTING: &str = "optim";
/// Ledger name of the lift-test settings.
const SIM_SETTING: &str = "sim";
/// Ledger name of the text of a hand config file (`--hand <file>.toml`).
const HAND_SETTING: &str = "hand";

/// A settings component of a run, for [`resolve`] and its messages.
#[derive(Clone, Copy)]
struct Component {
    /// Its name in the ledger.
    name: &'static str,
    /// What it is, in messages.
    what: &'static str,
    /// The command-line flag that gives it.
    flag: &'static str,
    /// Keys added after runs began to record their settings, with the value a run recorded
    /// without them ran with (`SimConfig::ADDED_KEYS`).
    added: &'static [(&'static str, &'static str)],
}

/// The settings a component's text means, read as `T`. Recorded text is completed first with
/// the values of the keys added since it was recorded (`added`), so that a run resumes with the
/// settings it ran with; a user's text is read as it is, every missing key meaning its default.
fn read_settings<T: serde::de::DeserializeOwned>(
    text: &str,
    added: &[(&str, &str)],
) -> Result<T, toml::de::Error> {
    let mut table: toml::Table = toml::from_str(text)?;
    for (key, value) in added {
        // A dotted key names a key inside a table (`fc.solver`).
        let mut path: Vec<&str> = key.split('.').collect();
        let Some(last) = path.pop() else { continue };
        let mut at = &mut table;
        for part in path {
            let entry = at.entry(part.to_string()).or_insert_with(|| toml::Value::Table(toml::Table::new()));
            match entry {
                toml::Value::Table(t) => at = t,
                // Not a table: deserializing says what is wrong with it.
                _ => return T::deserialize(table),
            }
        }
        if !at.contains_key(last) {
            let value: toml::Table = toml::from_str(&format!("v = {value}"))?;
            at.insert(last.to_string(), value["v"].clone());
        }
    }
    T::deserialize(table)
}

/// The settings of one component of a run: (the text the ledger records and the run's identity
/// hashes, the text workers are sent), both TOML with every field written out:
/// - a new run: the user's text (`given`) on top of this build's defaults, so that neither a
///   later build with other defaults nor a worker built from other sources changes what the run
///   computes; both texts are the same;
/// - a resumed run: the text recorded with it, and for the workers that text completed with the
///   keys added since ([`read_settings`]). Given text must mean the same settings; without it
///   the run keeps its own, and a note says where they differ from this build's defaults.
///
/// Refused: a run whose ledger recorded no settings (an older hugs started it, with its own
/// defaults, which this build cannot know) and recorded text this build does not read.
fn resolve<T>(
    c: Component,
    given: Option<&str>,
    recorded: Option<&std::collections::BTreeMap<String, String>>,
    notes: &mut Vec<String>,
) -> anyhow::Result<(String, String)>
where
    T: Serialize + serde::de::DeserializeOwned + Default,
{
    let given: Option<T> =
        given.map(|t| toml::from_str(t).with_context(|| format!("parsing {}", c.flag))).transpose()?;
    let Some(recorded) = recorded else {
        let text = toml::to_string(&given.unwrap_or_default())?;
        return Ok((text.clone(), text));
    };
    let Some(text) = recorded.get(c.name) else {
        bail!(
            "this run was started by an older hugs that did not record its {what} settings, so \
             whether this build's defaults are the ones it ran with cannot be told; finish it \
             with the build that started it, or choose another --out",
            what = c.what
        );
    };
    let ran: T = read_settings(text, c.added).with_context(|| {
        format!(
            "the {} settings recorded with this run do not parse with this build of hugs (a newer \
             build started it?); finish it with that build, or choose another --out",
            c.what
        )
    })?;
    match given {
        Some(given) => {
            let d = differences(&ran, &given)?;
            if !d.is_empty() {
                bail!(
                    "{} differs from the {} settings this run started with: {d} (run / given); \
                     resume without {0} to keep the run's own, or choose another --out",
                    c.flag,
                    c.what
                );
            }
        }
        None => {
            let d = differences(&ran, &T::default())?;
            if !d.is_empty() {
                notes.push(format!(
                    "the run keeps the {} settings it started with; they differ from this build's defaults in {d} (run / this build)",
                    c.what
                ));
            }
        }
    }
    Ok((text.clone(), toml::to_string(&ran)?))
}

/// Where two settings differ: `key: a / b` for every leaf (dotted keys; arrays compared whole),
/// comma-separated; empty when they are the same.
fn differences<T: Serialize>(a: &T, b: &T) -> anyhow::Result<String> {
    fn leaves(prefix: &str, v: &toml::Value, out: &mut std::collections::BTreeMap<String, String>) {
        match v {
            toml::Value::Table(t) => {
                for (k, v) in t {
                    let key = if prefix.is_empty() { k.clone() } else { format!("{prefix}.{k}") };
                    leaves(&key, v, out);
                }
            }
            other => {
                out.insert(prefix.to_string(), other.to_string());
            }
        }
    }
    let (mut la, mut lb) = (Default::default(), Default::default());
    leaves("", &toml::Value::try_from(a)?, &mut la);
    leaves("", &toml::Value::try_from(b)?, &mut lb);
    let keys: std::collections::BTreeSet<&String> = la.keys().chain(lb.keys()).collect();
    let none = String::from("(none)");
    Ok(keys
        .into_iter()
        .filter(|k| la.get(*k) != lb.get(*k))
        .map(|k| format!("{k}: {} / {}", la.get(k).unwrap_or(&none), lb.get(k).unwrap_or(&none)))
        .collect::<Vec<_>>()
        .join(", "))
}

/// Copies a trained prior (weights and sidecar) into the run directory unless the copy there
/// already has weights `sha`; returns the copy's absolute path.
fn copy_prior(src: &Path, dest: &Path, sha: &str) -> anyhow::Result<PathBuf> {
    use hugs_prior::learned::{SIDECAR_FILE, WEIGHTS_FILE};
    let have = hugs_prior::learned::LearnedPrior::load(dest).ok().map(|p| p.sidecar.weights_sha256);
    if have.as_deref() != Some(sha) {
        std::fs::create_dir_all(dest).with_context(|| format!("creating {}", dest.display()))?;
        for f in [WEIGHTS_FILE, SIDECAR_FILE] {
            let tmp = dest.join(format!("{f}.tmp"));
            std::fs::copy(src.join(f), &tmp)
                .with_context(|| format!("copying {} to {}", src.join(f).display(), tmp.display()))?;
            std::fs::rename(&tmp, dest.join(f))?;
        }
    }
    absolute(dest)
}
