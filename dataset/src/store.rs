//! A run in object storage: `--out s3://bucket/prefix` puts the run's files (`scenes.parquet`,
//! `objects/`, `grasps/`, `stats/`, `report.md`, `run.toml`) in an S3-compatible bucket through
//! the `object_store` crate, configured the standard way: `AWS_ENDPOINT_URL` (MinIO, Ceph, a local
//! server), `AWS_ACCESS_KEY_ID`, `AWS_SECRET_ACCESS_KEY`, `AWS_REGION`, `AWS_ALLOW_HTTP=true` for a
//! plain-HTTP endpoint.
//!
//! Every object is written with one PUT, which S3 makes visible only complete, and objects are
//! named by what they hold (a shard by its job), so a rewrite replaces the object whole. Nothing
//! here starts a multipart upload, so a writer killed mid-upload leaves nothing behind.
//!
//! [`Store`] is blocking: its requests run on one Tokio runtime of the process's own and the
//! caller waits on a channel, so it may be called from any thread, those of another runtime
//! (Zenoh's callbacks) included.

use std::path::{Path, PathBuf};
use std::sync::{Arc, OnceLock};
use std::time::Duration;

use bytes::Bytes;
use futures_util::{StreamExt as _, TryStreamExt as _};
use object_store::aws::AmazonS3Builder;
use object_store::path::Path as Key;
use object_store::{BackoffConfig, ClientOptions, ObjectStore, ObjectStoreExt as _, RetryConfig};

/// Where a run lives: a directory (a plain path or `file://…`) or a bucket (`s3://bucket/prefix`).
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Location {
    /// A directory of this host (or one every host mounts).
    Dir(PathBuf),
    /// An S3-compatible bucket and prefix, as `s3://bucket/prefix` (no trailing `/`).
    Bucket(String),
}

impl Location {
    /// Reads `--out`: `s3://bucket[/prefix]`, `file:///path` or a path. Another scheme, or an
    /// `s3://` without a bucket, is refused, saying what is accepted.
    pub fn parse(text: &str) -> Result<Location, StoreError> {
        let bad = |message: String| StoreError::Url { url: text.to_string(), message };
        if let Some(rest) = text.strip_prefix("s3://") {
            let rest = rest.trim_end_matches('/');
            let bucket = rest.split('/').next().unwrap_or_default();
            if bucket.is_empty() {
                return Err(bad("names no bucket (s3://bucket/prefix)".into()));
            }
            if rest.split('/').any(|part| part.is_empty() || part == "." || part == "..") {
                return Err(bad("has an empty, `.` or `..` part in its prefix".into()));
            }
            return Ok(Location::Bucket(format!("s3://{rest}")));
        }
        if let Some(path) = text.strip_prefix("file://") {
            if !path.starts_with('/') {
                return Err(bad("a file:// location needs an absolute path (file:///srv/runs/r)".into()));
            }
            return Ok(Location::Dir(PathBuf::from(path)));
        }
        if let Some((scheme, _)) = text.split_once("://") {
            return Err(bad(format!(
                "`{scheme}://` is not a run location this build writes to: give a path, file:///path or s3://bucket/prefix"
            )));
        }
        Ok(Location::Dir(PathBuf::from(text)))
    }

    /// The text of the location (a path as it is, a bucket as its URL).
    pub fn display(&self) -> String {
        match self {
            Location::Dir(p) => p.display().to_string(),
            Location::Bucket(url) => url.clone(),
        }
    }
}

/// Whether `text` names a bucket (`s3://…`) rather than a path.
pub fn is_bucket(text: &str) -> bool {
    text.starts_with("s3://")
}

/// What went wrong with the object store; every variant names the object or the store.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// The location does not parse.
    #[error("{url}: {message}")]
    Url {
        /// The location as given.
        url: String,
        /// What is wrong with it.
        message: String,
    },
    /// The store cannot be configured from the environment.
    #[error("{url}: cannot configure the S3 client: {message}")]
    Config {
        /// The store.
        url: String,
        /// The client's message.
        message: String,
    },
    /// The store refused the credentials.
    #[error(
        "{url}: {op} refused: {message}; check AWS_ACCESS_KEY_ID and AWS_SECRET_ACCESS_KEY (and AWS_SESSION_TOKEN) for this bucket"
    )]
    Credentials {
        /// The object.
        url: String,
        /// The request.
        op: &'static str,
        /// The store's message.
        message: String,
    },
    /// A request failed.
    #[error("{url}: {op}: {message}")]
    Request {
        /// The object.
        url: String,
        /// The request.
        op: &'static str,
        /// The store's message.
        message: String,
    },
    /// An object is larger than its reader takes.
    #[error("{url}: {size} bytes, more than the {max} this reader takes")]
    TooLarge {
        /// The object.
        url: String,
        /// Its size.
        size: u64,
        /// The most the reader takes.
        max: u64,
    },
    /// A local file cannot be read or written.
    #[error("{path}: {source}")]
    Local {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
}

/// One entry of a listing: the key relative to the run's prefix and the object's size.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Listed {
    /// The key below the run's prefix, e.g. `grasps/part-job-000001.parquet`.
    pub rel: String,
    /// Bytes.
    pub size: u64,
}

/// A run's prefix in an S3-compatible bucket, with blocking requests.
#[derive(Clone, Debug)]
pub struct Store {
    url: String,
    prefix: Key,
    inner: Arc<dyn ObjectStore>,
    /// The same bucket, with requests that fail fast (the start-up check).
    probe: Arc<dyn ObjectStore>,
}

/// The process's runtime for store requests (two threads: requests wait on the network).
fn runtime() -> &'static tokio::runtime::Runtime {
    static RT: OnceLock<tokio::runtime::Runtime> = OnceLock::new();
    RT.get_or_init(|| {
        tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .thread_name("hugs-store")
            .enable_all()
            .build()
            .expect("a Tokio runtime for the object store (threads, timers)")
    })
}

/// Runs `fut` on the store runtime and waits for it from any thread.
fn block<T: Send + 'static>(fut: impl Future<Output = T> + Send + 'static) -> T {
    let (tx, rx) = std::sync::mpsc::sync_channel(1);
    runtime().spawn(async move {
        let _ = tx.send(fut.await);
    });
    rx.recv().expect("the store runtime dropped a request")
}

impl Store {
    /// The bucket and prefix of `url` (`s3://bucket/prefix`), configured from the `AWS_*`
    /// environment. Nothing is sent yet: [`Store::check`] is the start-up check.
    pub fn open(url: &str) -> Result<Store, StoreError> {
        let Location::Bucket(url) = Location::parse(url)? else {
            return Err(StoreError::Url { url: url.into(), message: "not an s3:// location".into() });
        };
        // The TLS stack the HTTP client uses (rustls with ring, as Zenoh's); already installed
        // when Zenoh came first. (ring's provider is deprecated for lacking post-quantum key
        // exchange; it is the one this build has.)
        #[allow(deprecated)]
        let _ = rustls::crypto::ring::default_provider().install_default();
        let rest = url.trim_start_matches("s3://");
        let (bucket, prefix) = rest.split_once('/').unwrap_or((rest, ""));
        let build = |retry: RetryConfig, timeout: Duration| {
            // The timeouts first: the environment's client settings (AWS_ALLOW_HTTP) then go on
            // top of them, as AmazonS3Builder::from_env reads them.
            let options =
                ClientOptions::new().with_connect_timeout(Duration::from_secs(5)).with_timeout(timeout);
            let mut builder = AmazonS3Builder::new().with_client_options(options);
            for (key, value) in std::env::vars() {
                if key.starts_with("AWS_")
                    && let Ok(k) = key.to_ascii_lowercase().parse()
                {
                    builder = builder.with_config(k, value);
                }
            }
            builder
                .with_bucket_name(bucket)
                .with_retry(retry)
                .build()
                .map_err(|e| StoreError::Config { url: url.clone(), message: e.to_string() })
        };
        // Requests during a run ride out a restarting server for up to two minutes.
        let inner = build(
            RetryConfig {
                backoff: BackoffConfig::default(),
                max_retries: 10,
                retry_timeout: Duration::from_secs(120),
            },
            Duration::from_secs(60),
        )?;
        let probe = build(
            RetryConfig {
                backoff: BackoffConfig::default(),
                max_retries: 1,
                retry_timeout: Duration::from_secs(5),
            },
            Duration::from_secs(10),
        )?;
        Ok(Store {
            url: url.clone(),
            prefix: Key::from(prefix),
            inner: Arc::new(inner),
            probe: Arc::new(probe),
        })
    }

    /// The run's location, `s3://bucket/prefix`.
    pub fn url(&self) -> &str {
        &self.url
    }

    /// The URL of the object `rel` (relative to the run's prefix).
    pub fn url_of(&self, rel: &str) -> String {
        format!("{}/{}", self.url, rel.trim_start_matches('/'))
    }

    fn key(&self, rel: &str) -> Key {
        rel.split('/').filter(|p| !p.is_empty()).fold(self.prefix.clone(), |k, part| k.clone().join(part))
    }

    fn rel(&self, key: &Key) -> String {
        let prefix = self.prefix.as_ref();
        let k = key.as_ref();
        if prefix.is_empty() {
            k.to_string()
        } else {
            k.strip_prefix(prefix).unwrap_or(k).trim_start_matches('/').to_string()
        }
    }

    fn error(&self, rel: &str, op: &'static str, e: object_store::Error) -> StoreError {
        let url = self.url_of(rel);
        match e {
            object_store::Error::PermissionDenied { source, .. }
            | object_store::Error::Unauthenticated { source, .. } => {
                StoreError::Credentials { url, op, message: source.to_string() }
            }
            other => {
                let message = chain(&other);
                // Some servers answer a bad key with a plain 403 that the client reports as a
                // generic error: the words still say it.
                if ["InvalidAccessKeyId", "SignatureDoesNotMatch", "403 Forbidden", "AccessDenied"]
                    .iter()
                    .any(|w| message.contains(w))
                {
                    StoreError::Credentials { url, op, message }
                } else {
                    StoreError::Request { url, op, message }
                }
            }
        }
    }

    /// The start-up check, failing within seconds: the bucket answers a listing of the run's
    /// prefix with these credentials and, with `write`, takes a small object
    /// (`staging/.hugs-probe-<pid>`, where workers write their shards; deleted again where the key
    /// may). A wrong key, a missing bucket or an endpoint that does not answer is
    /// said here, not after the first job.
    pub fn check(&self, write: bool) -> Result<(), StoreError> {
        let (probe, prefix) = (self.probe.clone(), self.prefix.clone());
        let listed = block(async move { probe.list_with_delimiter(Some(&prefix)).await.map(|_| ()) });
        listed.map_err(|e| self.error("", "LIST", e))?;
        if write {
            let rel = format!("staging/.hugs-probe-{}", std::process::id());
            let (probe, key) = (self.probe.clone(), self.key(&rel));
            let put = block(async move {
                probe.put(&key, Bytes::from_static(b"probe\n").into()).await?;
                // A key that may not delete (a worker's needs only to put shards) leaves the
                // probe to the coordinator, which clears `staging/` when the run finishes.
                let _ = probe.delete(&key).await;
                Ok::<(), object_store::Error>(())
            });
            put.map_err(|e| self.error(&rel, "PUT", e))?;
        }
        Ok(())
    }

    /// Writes `bytes` as the object `rel` with one PUT: visible only complete, replacing what
    /// was there.
    pub fn put(&self, rel: &str, bytes: impl Into<Bytes>) -> Result<(), StoreError> {
        let (inner, key, bytes) = (self.inner.clone(), self.key(rel), bytes.into());
        block(async move { inner.put(&key, bytes.into()).await.map(|_| ()) })
            .map_err(|e| self.error(rel, "PUT", e))
    }

    /// Writes the local file `path` as the object `rel` ([`Store::put`]).
    pub fn put_file(&self, rel: &str, path: &Path) -> Result<(), StoreError> {
        let bytes =
            std::fs::read(path).map_err(|source| StoreError::Local { path: path.to_owned(), source })?;
        self.put(rel, bytes)
    }

    /// The object `rel`, or `None` when there is none; one larger than `max` bytes is an error
    /// (its body is not read).
    pub fn get(&self, rel: &str, max: u64) -> Result<Option<Bytes>, StoreError> {
        let (inner, key) = (self.inner.clone(), self.key(rel));
        let got = block(async move { get_bounded(inner.as_ref(), &key, max).await });
        self.got(rel, max, got)
    }

    /// What a [`get_bounded`] of `rel` means for its caller: the bytes, `None` for no such
    /// object, or the error that names it.
    fn got(
        &self,
        rel: &str,
        max: u64,
        got: object_store::Result<Result<Bytes, u64>>,
    ) -> Result<Option<Bytes>, StoreError> {
        match got {
            Ok(Ok(bytes)) => Ok(Some(bytes)),
            Ok(Err(size)) => Err(StoreError::TooLarge { url: self.url_of(rel), size, max }),
            Err(object_store::Error::NotFound { .. }) => Ok(None),
            Err(e) => Err(self.error(rel, "GET", e)),
        }
    }

    /// Whether the object `rel` exists.
    pub fn exists(&self, rel: &str) -> Result<bool, StoreError> {
        let (inner, key) = (self.inner.clone(), self.key(rel));
        match block(async move { inner.head(&key).await }) {
            Ok(_) => Ok(true),
            Err(object_store::Error::NotFound { .. }) => Ok(false),
            Err(e) => Err(self.error(rel, "HEAD", e)),
        }
    }

    /// Copies the object `from` to `to` inside the store (S3's CopyObject: `to` appears whole),
    /// replacing what `to` held.
    pub fn copy(&self, from: &str, to: &str) -> Result<(), StoreError> {
        let (inner, a, b) = (self.inner.clone(), self.key(from), self.key(to));
        block(async move { inner.copy(&a, &b).await }).map_err(|e| self.error(to, "COPY", e))
    }

    /// Deletes the object `rel`; one that is not there is no error.
    pub fn delete(&self, rel: &str) -> Result<(), StoreError> {
        let (inner, key) = (self.inner.clone(), self.key(rel));
        match block(async move { inner.delete(&key).await }) {
            Ok(()) | Err(object_store::Error::NotFound { .. }) => Ok(()),
            Err(e) => Err(self.error(rel, "DELETE", e)),
        }
    }

    /// Every object below `dir` (relative to the run's prefix, e.g. `grasps/`), at any depth,
    /// sorted by key.
    pub fn list(&self, dir: &str) -> Result<Vec<Listed>, StoreError> {
        let (inner, key) = (self.inner.clone(), self.key(dir));
        let metas = block(async move { inner.list(Some(&key)).try_collect::<Vec<_>>().await })
            .map_err(|e| self.error(dir, "LIST", e))?;
        let mut out: Vec<Listed> =
            metas.iter().map(|m| Listed { rel: self.rel(&m.location), size: m.size }).collect();
        out.sort_by(|a, b| a.rel.cmp(&b.rel));
        Ok(out)
    }

    /// Deletes every object below `dir`; returns how many there were.
    pub fn delete_all(&self, dir: &str) -> Result<usize, StoreError> {
        let listed = self.list(dir)?;
        let keys: Vec<Key> = listed.iter().map(|l| self.key(&l.rel)).collect();
        let n = keys.len();
        let inner = self.inner.clone();
        let deleted = block(async move {
            let stream = futures_util::stream::iter(keys.into_iter().map(Ok)).boxed();
            inner.delete_stream(stream).try_for_each(|_| async { Ok(()) }).await
        });
        match deleted {
            Ok(()) | Err(object_store::Error::NotFound { .. }) => Ok(n),
            Err(e) => Err(self.error(dir, "DELETE", e)),
        }
    }

    /// Reads the objects `rels` (up to 16 at once) and hands each to `each` in the order given,
    /// as it arrives: `None` for an object that is not there. At most 32 objects are held in
    /// memory at a time, however many there are.
    pub fn get_each(
        &self,
        rels: Vec<String>,
        max: u64,
        mut each: impl FnMut(&str, Result<Option<Bytes>, StoreError>),
    ) {
        let (tx, rx) = std::sync::mpsc::sync_channel(16);
        let inner = self.inner.clone();
        let keys: Vec<(String, Key)> = rels.iter().map(|r| (r.clone(), self.key(r))).collect();
        runtime().spawn(async move {
            let mut results = futures_util::stream::iter(keys)
                .map(|(rel, key)| {
                    let inner = inner.clone();
                    async move {
                        let got = get_bounded(inner.as_ref(), &key, max).await;
                        (rel, got)
                    }
                })
                .buffered(16);
            while let Some(item) = results.next().await {
                if tx.send(item).is_err() {
                    return;
                }
            }
        });
        for (rel, got) in rx {
            each(&rel, self.got(&rel, max, got));
        }
    }

    /// Downloads the object `rel` to `dest` (a temporary name beside it, renamed into place, so
    /// that processes filling one cache at once never see half a file). Returns false when the
    /// store has no such object.
    pub fn fetch(&self, rel: &str, dest: &Path) -> Result<bool, StoreError> {
        let Some(bytes) = self.get(rel, u64::MAX)? else { return Ok(false) };
        write_whole(dest, &bytes).map_err(|source| StoreError::Local { path: dest.to_owned(), source })?;
        Ok(true)
    }
}

/// Writes `bytes` to `path` (its folder made if missing) under a temporary name of this process's
/// own, renamed into place: processes filling one cache at once never see half a file.
pub fn write_whole(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir)?;
    }
    let tmp = hugs_schemas::temporary_path(path);
    std::fs::write(&tmp, bytes)?;
    std::fs::rename(&tmp, path)
}

/// The object at `key`: its bytes, or `Err(size)` when it holds more than `max` (the body is then
/// not read, and a body longer than its listed size is refused the same way).
async fn get_bounded(
    inner: &dyn ObjectStore,
    key: &Key,
    max: u64,
) -> object_store::Result<Result<Bytes, u64>> {
    let r = inner.get(key).await?;
    if r.meta.size > max {
        return Ok(Err(r.meta.size));
    }
    let bytes = r.bytes().await?;
    Ok(if bytes.len() as u64 > max { Err(bytes.len() as u64) } else { Ok(bytes) })
}

/// An error with its causes, `: `-separated; an S3 error document in it is cut down to the
/// status, its code and its message.
fn chain(e: &dyn std::error::Error) -> String {
    let mut s = e.to_string();
    let mut cause = e.source();
    while let Some(c) = cause {
        let text = c.to_string();
        if !s.contains(&text) {
            s.push_str(": ");
            s.push_str(&text);
        }
        cause = c.source();
    }
    tidy(&s)
}

/// `… status code: 403 Forbidden: <?xml …><Code>C</Code><Message>M</Message>…` → `403 Forbidden:
/// C: M` (what a user acts on); other text as it is.
fn tidy(s: &str) -> String {
    let tag = |name: &str| {
        let (open, close) = (format!("<{name}>"), format!("</{name}>"));
        let start = s.find(&open)? + open.len();
        let len = s[start..].find(&close)?;
        Some(s[start..start + len].to_string())
    };
    let Some(code) = tag("Code") else { return s.to_string() };
    let status = s
        .find("status code: ")
        .map(|i| &s[i + "status code: ".len()..])
        .and_then(|rest| rest.split(':').next())
        .unwrap_or("error");
    match tag("Message") {
        Some(m) => format!("{status}: {code}: {m}"),
        None => format!("{status}: {code}"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn locations_parse_into_paths_and_buckets_and_bad_ones_say_why() {
        assert_eq!(Location::parse("out/run").expect("path"), Location::Dir("out/run".into()));
        assert_eq!(Location::parse("file:///srv/r").expect("file"), Location::Dir("/srv/r".into()));
        assert_eq!(
            Location::parse("s3://b/runs/r1/").expect("s3"),
            Location::Bucket("s3://b/runs/r1".into())
        );
        assert_eq!(Location::parse("s3://b").expect("bucket"), Location::Bucket("s3://b".into()));
        for (bad, says) in [
            ("s3://", "names no bucket"),
            ("s3://b//r", "empty"),
            ("s3://b/../r", "`..`"),
            ("file://rel/path", "absolute path"),
            ("gs://b/r", "`gs://` is not a run location"),
        ] {
            let e = Location::parse(bad).expect_err(bad).to_string();
            assert!(e.contains(says) && e.starts_with(bad), "{bad}: {e}");
        }
    }

    #[test]
    fn an_s3_error_document_is_cut_down_to_its_code_and_message() {
        let raw = "Generic S3 error: Error performing GET http://h/b in 8ms - Server returned non-2xx status code: 403 Forbidden: <?xml version=\"1.0\"?>\n<Error><Code>SignatureDoesNotMatch</Code><Message>The signature does not match.</Message><RequestId>X</RequestId></Error>";
        assert_eq!(tidy(raw), "403 Forbidden: SignatureDoesNotMatch: The signature does not match.");
        assert_eq!(tidy("connection refused"), "connection refused");
    }

    #[test]
    fn keys_are_below_the_prefix_and_listings_relative_to_it() {
        let store = Store::open("s3://bucket/runs/r1").expect("no request is made");
        assert_eq!(store.key("grasps/part-a.parquet").as_ref(), "runs/r1/grasps/part-a.parquet");
        assert_eq!(store.rel(&store.key("grasps/part-a.parquet")), "grasps/part-a.parquet");
        assert_eq!(store.url_of("stats/summary.parquet"), "s3://bucket/runs/r1/stats/summary.parquet");
        let root = Store::open("s3://bucket").expect("no request is made");
        assert_eq!(root.key("scenes.parquet").as_ref(), "scenes.parquet");
        assert_eq!(root.rel(&root.key("objects/mug.obj")), "objects/mug.obj");
    }
}
