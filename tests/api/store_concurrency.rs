//! The store under concurrent writers: `BEGIN IMMEDIATE` plus the busy timeout means two
//! handles (two processes in the daemon + CLI case) writing at once never see `SQLITE_BUSY`,
//! and every segment commit moves the progress counter with its samples. The same on
//! PostgreSQL, where the two handles are two clients of the server.

use goniod::bsdf::{Angles, Hemisphere};
use goniod::store::{NewScan, ScanSource, SegmentRow, Store, StoredSample};

fn samples(n: u32, seed: u32) -> Vec<StoredSample> {
    (0..n)
        .map(|k| StoredSample {
            seq: k,
            time_s: k as f64 * 1e-3,
            outgoing: Angles::new(10.0 + seed as f64, k as f64 * 0.5),
            raw: 1000.0 + k as f64,
            range: 3,
            bsdf: 0.1 * (k % 7) as f64 - 0.01,
            flags: 0,
        })
        .collect()
}

on_both_databases!(two_handles_write_at_once_without_busy_errors);

fn two_handles_write_at_once_without_busy_errors(db: crate::common::TestDb) {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap()
        .block_on(two_handles_write_at_once(db));
}

async fn two_handles_write_at_once(db: crate::common::TestDb) {
    let dir = tempfile::tempdir().unwrap();
    let path = db.locator(&dir.path().join("x"));
    // Two independent handles (separate pools) open the fresh file at the same time.
    let (a, b) = tokio::join!(Store::open(&path), Store::open(&path));
    let (a, b) = (a.unwrap(), b.unwrap());
    let mut scans = Vec::new();
    for s in [&a, &b] {
        scans.push(
            s.create_scan(&NewScan::plain(
                "m",
                ScanSource::Device,
                "{}",
                "running",
                40 * 500,
            ))
            .await
            .unwrap(),
        );
    }
    let write = |store: Store, scan: i64| async move {
        for i in 0..40u32 {
            let row = SegmentRow {
                seg_index: i,
                block: 0,
                pass: "coarse",
                incident: Angles::new(0.0, 0.0),
                hemisphere: Hemisphere::Reflection,
                det_theta: Some(10.0),
                det_phi_from: Some(0.0),
                det_phi_to: Some(250.0),
                points: 500,
                lamp_monitor: None,
            };
            store
                .commit_segment(scan, None, &row, &samples(500, i))
                .await
                .unwrap();
            // Readers run alongside the writers (WAL).
            let _ = store.scan(scan).await.unwrap();
        }
    };
    tokio::join!(write(a.clone(), scans[0]), write(b.clone(), scans[1]));
    for &scan in &scans {
        let rec = a.scan(scan).await.unwrap();
        assert_eq!(rec.done_samples, 20_000);
        assert_eq!(a.sample_count(scan).await.unwrap(), 20_000);
        let segs = b.segments(scan, None).await.unwrap();
        assert_eq!(segs.len(), 40);
        // Bit-exact content, including the negative (noise) values.
        assert_eq!(segs[7].samples, samples(500, 7));
    }
}
