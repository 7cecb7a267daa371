//! The ledger against its contract: order, leases, idempotent commits, expiry, resume, and a
//! real crash (SIGKILL of a process in the middle of claiming and committing).

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Command, Stdio};

use hugs_coordinator::ledger::{Claim, CommitRecord, CommitRefused, Committed, Ledger, LedgerError, Opened};
use hugs_schemas::{ContactMode, Job, LeaseId};

fn jobs(n: usize) -> Vec<Job> {
    (0..n)
        .map(|i| Job {
            run_id: "run".into(),
            job_id: format!("job-{i:06}"),
            scene_ids: vec![format!("box/pose000/scale{:03}", 20 + i)],
            hand: "shadow".into(),
            modes: vec![ContactMode::SingleThree],
            budget_per_scene: 4,
            run_seed: 7,
        })
        .collect()
}

fn record(job: &str) -> CommitRecord {
    CommitRecord {
        shard_path: format!("grasps/part-{job}.parquet"),
        shard_sha256: format!("sha-{job}"),
        rows: 4,
        stats: Vec::new(),
    }
}

fn lease(l: &mut Ledger, worker: &str, now: u64) -> (String, LeaseId) {
    match l.claim(worker, now, 1_000).expect("claim") {
        Claim::Leased(lease) => (lease.job.job_id, lease.lease_id),
        other => panic!("expected a lease, got {other:?}"),
    }
}

#[test]
fn jobs_are_leased_in_order_and_the_run_finishes() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (mut l, opened) =
        Ledger::open(&dir.path().join("ledger.sqlite"), "run", "h1", &jobs(3)).expect("open");
    assert_eq!(opened, Opened::Fresh { jobs: 3 });
    let (a, la) = lease(&mut l, "w1", 0);
    let (b, lb) = lease(&mut l, "w2", 0);
    let (c, lc) = lease(&mut l, "w1", 0);
    assert_eq!([a.as_str(), b.as_str(), c.as_str()], ["job-000000", "job-000001", "job-000002"]);
    assert!(la != lb && lb != lc && la != lc, "lease ids differ");
    assert_eq!(l.claim("w3", 0, 1_000).expect("claim"), Claim::NoneYet);
    for (job, worker, lease_id) in [(&a, "w1", la), (&b, "w2", lb), (&c, "w1", lc)] {
        assert_eq!(l.commit(worker, job, &lease_id, &record(job)).expect("commit"), Ok(Committed::Recorded));
    }
    assert_eq!(l.claim("w3", 0, 1_000).expect("claim"), Claim::Finished);
    let counts = l.counts().expect("counts");
    assert_eq!((counts.committed, counts.rows, counts.total()), (3, 12, 3));
}

#[test]
fn claims_in_one_transaction_lease_as_claims_one_by_one_do_and_survive_a_reopen() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("l.sqlite");
    let (mut l, _) = Ledger::open(&path, "run", "h", &jobs(3)).expect("open");
    let claims = l.claim_many(&["w1", "w2", "w1", "w3"], 0, 1_000).expect("claims");
    let leased: Vec<(String, String, LeaseId)> = claims[..3]
        .iter()
        .zip(["w1", "w2", "w1"])
        .map(|(c, w)| match c {
            Claim::Leased(lease) => (lease.job.job_id.clone(), w.to_string(), lease.lease_id),
            other => panic!("expected a lease, got {other:?}"),
        })
        .collect();
    let ids: Vec<&str> = leased.iter().map(|l| l.0.as_str()).collect();
    assert_eq!(ids, ["job-000000", "job-000001", "job-000002"]);
    assert!(leased[0].2 != leased[1].2 && leased[1].2 != leased[2].2, "lease ids differ");
    assert_eq!(claims[3], Claim::NoneYet, "the fourth claim finds every job leased");
    assert!(l.claim_many(&[], 0, 1_000).expect("no claims").is_empty());
    // Each lease is its worker's: the heartbeat of the holder extends it, another's does not.
    for (job, worker, lease_id) in &leased {
        assert!(!l.heartbeat("w9", lease_id, 10, 1_000).expect("heartbeat"), "{job}");
        assert!(l.heartbeat(worker, lease_id, 10, 1_000).expect("heartbeat"), "{job}");
    }
    for (job, worker, lease_id) in &leased[..2] {
        assert_eq!(l.commit(worker, job, lease_id, &record(job)).expect("commit"), Ok(Committed::Recorded));
    }
    drop(l);
    // Reopened: the commits are there, the open lease went back, and new lease ids are new.
    let (mut l, _) = Ledger::open(&path, "run", "h", &jobs(3)).expect("reopen");
    assert_eq!(l.counts().expect("counts").committed, 2);
    let again = l.claim_many(&["w4", "w5"], 0, 1_000).expect("claims");
    match &again[0] {
        Claim::Leased(lease) => {
            assert_eq!(lease.job.job_id, "job-000002");
            assert!(leased.iter().all(|l| l.2 != lease.lease_id), "lease id {} reused", lease.lease_id);
        }
        other => panic!("expected a lease, got {other:?}"),
    }
    assert_eq!(again[1], Claim::NoneYet);
}

#[test]
fn commits_are_idempotent_and_conflicts_and_unknown_jobs_are_refused() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (mut l, _) = Ledger::open(&dir.path().join("l.sqlite"), "run", "h", &jobs(2)).expect("open");
    let (a, la) = lease(&mut l, "w1", 0);
    assert_eq!(l.commit("w1", &a, &la, &record(&a)).expect("commit"), Ok(Committed::Recorded));
    assert_eq!(l.commit("w1", &a, &la, &record(&a)).expect("again"), Ok(Committed::AlreadyRecorded));
    let mut other = record(&a);
    other.shard_sha256 = "different".into();
    assert!(matches!(
        l.commit("w1", &a, &la, &other).expect("conflict"),
        Err(CommitRefused::Conflict { .. })
    ));
    assert_eq!(
        l.commit("w1", "job-999999", &la, &record("job-999999")).expect("unknown"),
        Err(CommitRefused::UnknownJob("job-999999".into()))
    );
    assert_eq!(l.counts().expect("counts").committed, 1);
    assert_eq!(l.committed().expect("committed")[0].record, record(&a));
}

#[test]
fn expired_leases_go_back_and_only_the_holder_of_a_lease_commits() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (mut l, _) = Ledger::open(&dir.path().join("l.sqlite"), "run", "h", &jobs(2)).expect("open");
    let (a, la) = lease(&mut l, "slow", 0);
    assert!(l.heartbeat("slow", &la, 500, 1_000).expect("heartbeat"), "a held lease extends");
    assert!(!l.heartbeat("other", &la, 500, 1_000).expect("heartbeat"), "only by its holder");
    assert_eq!(l.expire(1_400).expect("expire"), 0, "the heartbeat moved the deadline to 1,500");
    assert_eq!(l.expire(1_600).expect("expire"), 1);
    assert!(!l.heartbeat("slow", &la, 1_600, 1_000).expect("heartbeat"), "an expired lease is gone");
    let (a2, la2) = lease(&mut l, "fast", 1_600);
    assert_eq!(a2, a, "the expired job is leased again first");
    assert_ne!(la2, la);
    // The slow worker's lease is gone: its commit is refused. So is any commit that names the
    // lease with another worker, or the worker with another lease.
    for (worker, lease_id) in [("slow", la), ("slow", la2), ("fast", la), ("other", la2)] {
        assert!(
            matches!(
                l.commit(worker, &a, &lease_id, &record(&a)).expect("commit"),
                Err(CommitRefused::NotHeld { .. })
            ),
            "{worker} with {lease_id}"
        );
    }
    assert_eq!(l.counts().expect("counts").committed, 0);
    assert_eq!(l.commit("fast", &a, &la2, &record(&a)).expect("holder"), Ok(Committed::Recorded));
    assert_eq!(l.commit("fast", &a, &la2, &record(&a)).expect("retry"), Ok(Committed::AlreadyRecorded));
    assert_eq!(l.counts().expect("counts").committed, 1);
    // A worker that vanishes gives its jobs back.
    let (b, _) = lease(&mut l, "gone", 2_000);
    assert_eq!(l.release_worker("gone").expect("release"), 1);
    assert_eq!(lease(&mut l, "w", 2_000).0, b);
    // A committed job whose shard went bad is reopened.
    assert!(l.reopen(&a).expect("reopen"));
    assert_eq!(l.counts().expect("counts").committed, 0);
}

#[test]
fn a_job_that_loses_every_lease_is_given_up_and_a_higher_limit_offers_it_again() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("l.sqlite");
    let (mut l, _) = Ledger::open(&path, "run", "h", &jobs(2)).expect("open");
    l.set_max_leases(3);
    // job-000000 takes down each worker that runs it: its lease expires three times.
    let mut now = 0;
    for round in 0..3 {
        let (job, _) = lease(&mut l, &format!("w{round}"), now);
        assert_eq!(job, "job-000000", "round {round}: the expired job is offered first");
        now += 2_000;
        assert_eq!(l.expire(now).expect("expire"), 1);
    }
    // It is no longer offered; the healthy job is, and once that commits the run is finished.
    let (b, lb) = lease(&mut l, "healthy", now);
    assert_eq!(b, "job-000001");
    assert_eq!(l.claim("other", now, 1_000).expect("claim"), Claim::NoneYet, "job-000001 is still leased");
    l.commit("healthy", &b, &lb, &record(&b)).expect("commit").expect("recorded");
    assert_eq!(l.claim("other", now, 1_000).expect("claim"), Claim::Finished);
    let counts = l.counts().expect("counts");
    assert_eq!((counts.pending, counts.leased, counts.committed, counts.given_up), (0, 0, 1, 1));
    assert_eq!(counts.total(), 2);
    assert!(counts.done());
    assert_eq!(l.given_up().expect("given up"), vec![("job-000000".to_string(), 3)]);
    drop(l);
    // A rerun with a higher limit offers it again (the limit is not stored).
    let (mut l, _) = Ledger::open(&path, "run", "h", &jobs(2)).expect("reopen");
    l.set_max_leases(4);
    assert_eq!(l.counts().expect("counts").given_up, 0);
    assert_eq!(lease(&mut l, "w", now).0, "job-000000");
    assert!(l.given_up().expect("given up").is_empty());
}

#[test]
fn a_released_lease_requeues_the_job_at_once_and_counts_only_when_charged() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (mut l, _) = Ledger::open(&dir.path().join("l.sqlite"), "run", "h", &jobs(2)).expect("open");
    l.set_max_leases(2);
    // An innocent release (the worker leaves for its own reasons) does not count: the job can be
    // released any number of times and is still offered.
    for round in 0..4 {
        let (job, lease_id) = lease(&mut l, "w", 0);
        assert_eq!(job, "job-000000", "round {round}");
        assert!(!l.release("other", &job, &lease_id, false).expect("release"), "only by its holder");
        assert!(!l.release("w", "job-000001", &lease_id, false).expect("release"), "only that job");
        assert!(l.release("w", &job, &lease_id, false).expect("release"));
        assert!(!l.release("w", &job, &lease_id, false).expect("release"), "once");
        assert_eq!(l.counts().expect("counts").pending, 2, "back in the queue before any deadline");
    }
    // A charged release counts: two of them (the limit) give the job up, no deadline needed.
    for _ in 0..2 {
        let (job, lease_id) = lease(&mut l, "w", 0);
        assert_eq!(job, "job-000000");
        assert!(l.release("w", &job, &lease_id, true).expect("release"));
    }
    assert_eq!(l.given_up().expect("given up"), vec![("job-000000".to_string(), 2)]);
    assert_eq!(lease(&mut l, "w", 0).0, "job-000001");
}

#[test]
fn reopening_resumes_the_run_and_refuses_another_one() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("l.sqlite");
    {
        let (mut l, _) = Ledger::open(&path, "run", "h", &jobs(3)).expect("open");
        let (a, la) = lease(&mut l, "w", 0);
        l.commit("w", &a, &la, &record(&a)).expect("commit").expect("recorded");
        let _ = lease(&mut l, "w", 0);
    }
    let (mut l, opened) = Ledger::open(&path, "run", "h", &jobs(3)).expect("reopen");
    assert_eq!(opened, Opened::Resumed { committed: 1, requeued: 1 });
    assert_eq!(l.counts().expect("counts").pending, 2);
    let (next, _) = lease(&mut l, "w", 0);
    assert_eq!(next, "job-000001");
    drop(l);
    for (run, hash) in [("other", "h"), ("run", "other-config")] {
        match Ledger::open(&path, run, hash, &jobs(3)) {
            Err(e @ LedgerError::OtherRun { .. }) => {
                assert!(e.to_string().contains("belongs to run `run`"), "{e}");
            }
            Err(e) => panic!("wrong error: {e}"),
            Ok(_) => panic!("opened another run's ledger"),
        }
    }
}

/// The child half of the crash test: claims and commits until killed, printing each job id
/// after its commit returned.
#[test]
#[ignore = "run by the crash test as a child process"]
fn crash_child() {
    let Ok(path) = std::env::var("HUGS_LEDGER_CRASH_CHILD") else { return };
    let (mut l, _) = Ledger::open(Path::new(&path), "run", "h", &jobs(200)).expect("open");
    let mut now = 0;
    while let Claim::Leased(lease) = l.claim("child", now, 60_000).expect("claim") {
        now += 1;
        // Every third job stays leased a little longer, so a crash finds some leased.
        if now % 3 == 0 {
            let _ = l.claim("child", now, 60_000).expect("claim");
        }
        let id = lease.job.job_id.clone();
        l.commit("child", &id, &lease.lease_id, &record(&id)).expect("commit").expect("recorded");
        println!("committed {id}");
    }
}

#[test]
fn a_killed_process_loses_no_commit() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("l.sqlite");
    let mut child = Command::new(std::env::current_exe().expect("test binary"))
        .args(["--exact", "crash_child", "--ignored", "--nocapture", "--test-threads", "1"])
        .env("HUGS_LEDGER_CRASH_CHILD", &path)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("child starts");
    let stdout = child.stdout.take().expect("stdout");
    let mut reported = Vec::new();
    for line in BufReader::new(stdout).lines() {
        let line = line.expect("line");
        if let Some(id) = line.strip_prefix("committed ") {
            reported.push(id.to_string());
            if reported.len() == 40 {
                child.kill().expect("SIGKILL");
                break;
            }
        }
    }
    let _ = child.wait();
    assert_eq!(reported.len(), 40, "the child committed before it was killed");
    let (l, opened) = Ledger::open(&path, "run", "h", &jobs(200)).expect("reopen after the crash");
    let Opened::Resumed { committed, .. } = opened else { panic!("not resumed: {opened:?}") };
    let done: Vec<String> = l.committed().expect("committed").into_iter().map(|c| c.job_id).collect();
    for id in &reported {
        assert!(done.contains(id), "{id} was reported committed but is not in the ledger");
    }
    assert!(committed >= 40);
    let counts = l.counts().expect("counts");
    assert_eq!(counts.total(), 200);
    assert_eq!(counts.leased, 0, "leases of the dead process are back in the queue");
}

#[test]
fn commits_are_timed_and_a_ledger_of_an_older_version_opens_for_a_report() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("ledger.sqlite");
    let wall = || {
        std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).expect("clock").as_millis() as u64
    };
    let before = wall();
    let (mut l, _) = Ledger::open(&path, "run", "h", &jobs(2)).expect("open");
    let (a, la) = lease(&mut l, "w1", 0);
    l.commit("w1", &a, &la, &record(&a)).expect("commit").expect("recorded");
    let after = wall();
    let created = l.created_ms().expect("created").expect("a new ledger records its creation");
    let at = l.committed().expect("committed")[0].committed_ms.expect("a commit records its time");
    assert!(before <= created && created <= at && at <= after, "{before} ≤ {created} ≤ {at} ≤ {after}");
    assert!(l.reopen(&a).expect("reopen"));
    drop(l);

    // A ledger written before commit times: no column, no creation time.
    let conn = rusqlite::Connection::open(&path).expect("sqlite");
    conn.execute_batch(
        "ALTER TABLE jobs DROP COLUMN committed_ms; DELETE FROM meta WHERE key = 'created_ms';",
    )
    .expect("make it old");
    drop(conn);
    let l = Ledger::open_existing(&path).expect("an older ledger opens");
    assert_eq!(l.run_id().expect("run id"), "run");
    assert_eq!(l.created_ms().expect("created"), None);
    assert!(l.committed().expect("committed").is_empty());
    drop(l);
    let (mut l, _) = Ledger::open(&path, "run", "h", &jobs(2)).expect("resume the older ledger");
    let (b, lb) = lease(&mut l, "w1", 0);
    l.commit("w1", &b, &lb, &record(&b)).expect("commit").expect("recorded");
    assert!(l.committed().expect("committed")[0].committed_ms.is_some());

    for (bad, why) in
        [(dir.path().join("none.sqlite"), "no such file"), (dir.path().join("plain.sqlite"), "no `meta`")]
    {
        if why != "no such file" {
            rusqlite::Connection::open(&bad)
                .expect("sqlite")
                .execute_batch("CREATE TABLE t (x)")
                .expect("table");
        }
        match Ledger::open_existing(&bad) {
            Err(e @ LedgerError::NotARun { .. }) => assert!(e.to_string().contains(why), "{e}"),
            Err(e) => panic!("{}: {e}", bad.display()),
            Ok(_) => panic!("{} is not a run's ledger", bad.display()),
        }
    }
}
