//! A worker of a run whose files live in a bucket (`s3://bucket/prefix`): the run's catalog, the
//! meshes its jobs need and the prior are fetched once into a local cache, which the stages read
//! as a run directory; each shard the sink writes there is put into the bucket under its lease's
//! staged name (one PUT: visible only complete) before it is committed.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use hugs_dataset::{Store, sha256_bytes, sha256_file};
use hugs_schemas::{Job, RunInfo};

use crate::context::RunContext;

/// The largest catalog a worker reads (157K scenes take a few MiB).
const MAX_CATALOG_BYTES: u64 = 1 << 30;

/// A bucket run as this worker holds it: the store and the local cache of its files.
pub struct Cache {
    /// The run's bucket and prefix.
    pub store: Store,
    /// The cache: `scenes.parquet`, `objects/…`, `prior/`, `staging/` (the sink's shards before
    /// they are put into the bucket).
    pub dir: PathBuf,
    /// The bucket's objects below `objects/`, listed once: (key, size).
    objects: HashMap<String, u64>,
}

/// The default root of workers' caches: `$XDG_CACHE_HOME/hugs` (`~/.cache/hugs`).
fn default_root() -> anyhow::Result<PathBuf> {
    if let Some(d) = std::env::var_os("XDG_CACHE_HOME").filter(|v| !v.is_empty()) {
        return Ok(PathBuf::from(d).join("hugs"));
    }
    let home =
        std::env::var_os("HOME").context("neither XDG_CACHE_HOME nor HOME is set: give --cache DIR")?;
    Ok(PathBuf::from(home).join(".cache/hugs"))
}

impl Cache {
    /// Opens the run's bucket `url` (checked at once: a wrong key or an endpoint that does not
    /// answer fails here, saying so) and fills the cache below `root` with the run's catalog and
    /// prior. The cache of a run is named by its id and its catalog's sha256, so a new run under
    /// the same prefix never reads another's files.
    pub fn open(url: &str, info: &RunInfo, root: Option<&Path>) -> anyhow::Result<Cache> {
        let store = Store::open(url)?;
        store.check(true).context("checking the run's bucket (AWS_* settings)")?;
        let Some(catalog) = store.get("scenes.parquet", MAX_CATALOG_BYTES)? else {
            bail!("{} has no scenes.parquet: is this the bucket and prefix the coordinator writes to?", url);
        };
        let root = match root {
            Some(r) => r.to_path_buf(),
            None => default_root()?,
        };
        let sha = sha256_bytes(&catalog);
        let dir = root.join(format!("{}-{}", info.run_id, &sha[..16]));
        let path = dir.join("scenes.parquet");
        if !path.exists() {
            hugs_dataset::store::write_whole(&path, &catalog)
                .with_context(|| format!("writing {}", path.display()))?;
        }
        if let (Some(_), Some(want)) = (&info.prior_model, &info.prior_model_sha256) {
            use hugs_prior::learned::{SIDECAR_FILE, WEIGHTS_FILE};
            let weights = dir.join("prior").join(WEIGHTS_FILE);
            if sha256_file(&weights).ok().as_ref() != Some(want) {
                for f in [SIDECAR_FILE, WEIGHTS_FILE] {
                    let rel = format!("prior/{f}");
                    anyhow::ensure!(store.fetch(&rel, &dir.join(&rel))?, "{} is missing", store.url_of(&rel));
                }
                let got = sha256_file(&weights).with_context(|| format!("reading {}", weights.display()))?;
                anyhow::ensure!(
                    got == *want,
                    "{} has sha256 {got}, the run names {want}",
                    store.url_of(&format!("prior/{WEIGHTS_FILE}"))
                );
            }
        }
        let objects = store.list("objects/")?.into_iter().map(|l| (l.rel, l.size)).collect();
        Ok(Cache { store, dir, objects })
    }

    /// Fetches what the job's scenes need and the cache lacks: each mesh and its convex pieces
    /// (`<stem>.pieces/…`).
    pub fn fetch_for(&self, ctx: &RunContext, job: &Job) -> anyhow::Result<()> {
        for id in &job.scene_ids {
            let Some(&i) = ctx.index.get(id) else { continue };
            let mesh = PathBuf::from(&ctx.scenes[i as usize].mesh_path);
            if mesh.exists() {
                continue;
            }
            let Ok(rel) = mesh.strip_prefix(&self.dir) else {
                bail!("scene {id}: its mesh {} lies outside the run's bucket", mesh.display());
            };
            let rel = rel.display().to_string();
            let stem = rel.rsplit_once('.').map_or(rel.as_str(), |(s, _)| s);
            let pieces = format!("{stem}.pieces/");
            for key in self.objects.keys().filter(|k| k.starts_with(&pieces)) {
                self.store.fetch(key, &self.dir.join(key))?;
            }
            if !self.store.fetch(&rel, &mesh)? {
                bail!("scene {id}: {} is missing", self.store.url_of(&rel));
            }
        }
        Ok(())
    }

    /// Puts the shard the sink wrote at `rel` in the cache into the bucket under the same key;
    /// returns its sha256. The local file is removed once it is in the bucket.
    pub fn put_shard(&self, rel: &str) -> anyhow::Result<String> {
        let path = self.dir.join(rel);
        let bytes = std::fs::read(&path).with_context(|| format!("reading back {}", path.display()))?;
        let sha = sha256_bytes(&bytes);
        self.store.put(rel, bytes)?;
        let _ = std::fs::remove_file(&path);
        Ok(sha)
    }

    /// Whether the bucket says the run is finished.
    pub fn finished(&self) -> bool {
        finished_in(&self.store)
    }
}

/// Whether the run in `store` is marked finished (an unanswered request says no).
pub fn finished_in(store: &Store) -> bool {
    store.exists(hugs_dataset::FINISHED).unwrap_or(false)
}
