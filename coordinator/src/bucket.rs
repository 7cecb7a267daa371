//! A run whose files live in object storage (`--out s3://bucket/prefix`): what the coordinator
//! puts there and checks there. The ledger stays a SQLite file on the coordinator's host (the
//! run's local directory, `RunSettings::out`); the bucket holds the catalog and its meshes, the
//! prior, the shards, the statistics, the report and, once the run finishes, a copy of the ledger
//! (`ledger.sqlite`). `ledger.location` in the bucket says which host and file hold the live
//! ledger, so that a coordinator started elsewhere does not begin the run again.
//!
//! Workers put a shard with one PUT under its lease's staged name; the coordinator reads it back
//! (size bounded, sha256 and every row checked, [`crate::verify::ShardCheck`]) and copies it to
//! `grasps/part-<job>.parquet` once the ledger recorded the commit. A retried job's commit
//! replaces its own shard.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use hugs_dataset::{Store, sha256_bytes};
use hugs_schemas::SceneRow;

use crate::ledger::{CommittedJob, Ledger};
use crate::verify::MAX_SHARD_BYTES;

/// The object that names the host and file of a bucket run's ledger.
pub const LEDGER_LOCATION: &str = "ledger.location";
/// The copy of the ledger a coordinator uploads when the run finishes.
pub const LEDGER_COPY: &str = "ledger.sqlite";

/// This host's name, for `ledger.location`.
fn host() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname").map(|h| h.trim().to_string()).unwrap_or_default()
}

/// Makes `ledger` (a local path) the ledger of the run in `store`, before it is opened:
/// - a ledger file already there is the run's (this host ran it);
/// - else the bucket's copy of a finished run's ledger is downloaded to it (a finished run moves
///   to another coordinator host with its bucket), and a note says so;
/// - else a bucket whose `ledger.location` names another ledger, or that holds shards without
///   any, is refused: starting a new ledger would run every job again;
/// - else (a new run) the bucket records where the ledger is.
pub fn claim_ledger(store: &Store, ledger: &Path) -> anyhow::Result<Option<String>> {
    let here = format!("{}:{}", host(), ledger.display());
    let recorded =
        store.get(LEDGER_LOCATION, 64 << 10)?.map(|b| String::from_utf8_lossy(&b).trim().to_string());
    let mut note = None;
    if !ledger.exists() {
        if let Some(dir) = ledger.parent() {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        }
        if store.fetch(LEDGER_COPY, ledger)? {
            note = Some(format!(
                "the ledger is {}, downloaded from {} (the copy uploaded when the run last finished)",
                ledger.display(),
                store.url_of(LEDGER_COPY)
            ));
        } else if let Some(at) = recorded.as_ref().filter(|at| **at != here) {
            bail!(
                "the ledger of the run in {} is {at} ({} says so), and there is no {}: run the coordinator there, or copy that file here and give --ledger {}",
                store.url(),
                store.url_of(LEDGER_LOCATION),
                ledger.display(),
                ledger.display()
            );
        } else if let Some(first) = store.list("grasps/")?.first() {
            bail!(
                "{} holds shards ({} …) but no ledger names them: give --ledger with the run's ledger, or delete {} to start the run again",
                store.url(),
                first.rel,
                store.url_of("grasps/")
            );
        }
    }
    if recorded.as_deref() != Some(here.as_str()) {
        store.put(LEDGER_LOCATION, format!("{here}\n"))?;
    }
    Ok(note)
}

/// The committed jobs whose shard in the bucket is missing or no longer the bytes the ledger
/// recorded (a listing for sizes, then each shard of the right size read and hashed, 16 at
/// once); their ids.
pub fn changed_shards(store: &Store, committed: &[CommittedJob]) -> anyhow::Result<Vec<String>> {
    let sizes: HashMap<String, u64> = store.list("grasps/")?.into_iter().map(|l| (l.rel, l.size)).collect();
    let by_path: HashMap<&str, &CommittedJob> =
        committed.iter().map(|j| (j.record.shard_path.as_str(), j)).collect();
    let mut changed: Vec<String> = Vec::new();
    let mut read = Vec::new();
    for job in committed {
        match sizes.get(&job.record.shard_path) {
            Some(&size) if size > 0 && size <= MAX_SHARD_BYTES => read.push(job.record.shard_path.clone()),
            _ => changed.push(job.job_id.clone()),
        }
    }
    let mut failure = None;
    store.get_each(read, MAX_SHARD_BYTES, |rel, got| {
        let job = by_path[rel];
        match got {
            Ok(Some(bytes)) if sha256_bytes(&bytes) == job.record.shard_sha256 => {}
            Ok(_) | Err(hugs_dataset::StoreError::TooLarge { .. }) => changed.push(job.job_id.clone()),
            Err(e) => {
                failure.get_or_insert(e);
            }
        }
    });
    if let Some(e) = failure {
        return Err(e).context("reading the committed shards back");
    }
    changed.sort();
    Ok(changed)
}

/// Puts what workers read into the bucket: `scenes.parquet` with every mesh named relative to
/// the bucket's prefix (`objects/<file>` for a mesh outside the catalog's folder), the meshes and
/// their convex pieces (`<stem>.pieces/`) where the bucket lacks them or holds another size, and
/// the prior's files. `work` is a local folder for the catalog's copy.
pub fn publish(
    store: &Store,
    catalog: &Path,
    scenes: &[SceneRow],
    prior: Option<&Path>,
    work: &Path,
) -> anyhow::Result<()> {
    let home = std::path::absolute(catalog.parent().unwrap_or(Path::new(".")))?;
    // Local file → its key below the prefix.
    let mut files: BTreeMap<PathBuf, String> = BTreeMap::new();
    let mut taken: HashMap<String, PathBuf> = HashMap::new();
    let mut rows = Vec::with_capacity(scenes.len());
    let mut keys: HashMap<String, String> = HashMap::new();
    for sc in scenes {
        let rel = match keys.get(&sc.mesh_path) {
            Some(rel) => rel.clone(),
            None => {
                let mesh = PathBuf::from(&sc.mesh_path);
                let rel = match mesh.strip_prefix(&home) {
                    Ok(inside) => inside.display().to_string(),
                    Err(_) => format!(
                        "objects/{}",
                        mesh.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default()
                    ),
                };
                if let Some(other) = taken.insert(rel.clone(), mesh.clone())
                    && other != mesh
                {
                    bail!(
                        "the meshes {} and {} would both be {} in the bucket; give them different file names",
                        other.display(),
                        mesh.display(),
                        store.url_of(&rel)
                    );
                }
                files.insert(mesh.clone(), rel.clone());
                let pieces = mesh.with_file_name(format!(
                    "{}.pieces",
                    mesh.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default()
                ));
                if let Ok(entries) = std::fs::read_dir(&pieces) {
                    let dir = rel.rsplit_once('/').map(|(d, _)| format!("{d}/")).unwrap_or_default();
                    for e in entries.flatten() {
                        let p = e.path();
                        if p.is_file() {
                            let name =
                                p.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
                            let stem = pieces
                                .file_name()
                                .map(|n| n.to_string_lossy().into_owned())
                                .unwrap_or_default();
                            files.insert(p, format!("{dir}{stem}/{name}"));
                        }
                    }
                }
                keys.insert(sc.mesh_path.clone(), rel.clone());
                rel
            }
        };
        rows.push(SceneRow { mesh_path: rel, ..sc.clone() });
    }
    let mut have: HashMap<String, u64> = HashMap::new();
    let mut dirs: Vec<String> =
        files.values().filter_map(|k| k.split_once('/').map(|(d, _)| format!("{d}/"))).collect();
    dirs.sort();
    dirs.dedup();
    for dir in dirs {
        have.extend(store.list(&dir)?.into_iter().map(|l| (l.rel, l.size)));
    }
    for (path, key) in &files {
        let size = std::fs::metadata(path).with_context(|| format!("the mesh {}", path.display()))?.len();
        if have.get(key) != Some(&size) {
            store.put_file(key, path)?;
        }
    }
    let copy = work.join("bucket-scenes.parquet");
    hugs_dataset::write_catalog(&rows, &copy)?;
    store.put_file("scenes.parquet", &copy)?;
    let _ = std::fs::remove_file(&copy);
    if let Some(dir) = prior {
        for f in [hugs_prior::learned::WEIGHTS_FILE, hugs_prior::learned::SIDECAR_FILE] {
            store.put_file(&format!("prior/{f}"), &dir.join(f))?;
        }
    }
    Ok(())
}

/// Uploads a finished run's files from its local directory `local` (`stats/`, `report.md`,
/// `run.toml` when there is one) and a copy of its ledger, then marks the run `finished` in the
/// bucket; staged shards are deleted first.
pub fn upload_finished(store: &Store, local: &Path, ledger: &Ledger) -> anyhow::Result<()> {
    store.delete_all("staging/")?;
    for rel in ["stats/jobs.parquet", "stats/summary.parquet", "report.md", "run.toml"] {
        let path = local.join(rel);
        if path.exists() {
            store.put_file(rel, &path)?;
        }
    }
    let copy = local.join(".ledger-copy.sqlite");
    ledger.snapshot(&copy)?;
    store.put_file(LEDGER_COPY, &copy)?;
    let _ = std::fs::remove_file(&copy);
    store.put(hugs_dataset::FINISHED, &b"finished\n"[..])?;
    Ok(())
}
