//! Segments: the checkpoint unit. A segment row, its sample BLOB and the scan's progress
//! counter are written in one `BEGIN IMMEDIATE` transaction, so after a crash the database holds
//! either the whole segment or none of it, and `done_samples` never disagrees with the data.

use super::codec::{self, StoredSample};
use super::{Store, StoreError};
use crate::bsdf::{Angles, Hemisphere};
use sqlx::Row;

/// What describes a segment besides its samples (the geometry it was planned with).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SegmentRow {
    pub seg_index: u32,
    pub block: u32,
    /// `coarse` or `peak`.
    pub pass: &'static str,
    pub incident: Angles,
    pub hemisphere: Hemisphere,
    /// Detector polar axis and azimuth range of the sweep (device segments; none for imports).
    pub det_theta: Option<f64>,
    pub det_phi_from: Option<f64>,
    pub det_phi_to: Option<f64>,
    /// Planned point count.
    pub points: u32,
    /// Lamp-monitor reading taken with the segment, if any.
    pub lamp_monitor: Option<f64>,
}

/// A stored segment with its samples.
#[derive(Clone, Debug, PartialEq)]
pub struct SegmentRecord {
    pub seg_index: u32,
    pub block: u32,
    pub pass: String,
    pub incident: Angles,
    pub hemisphere: Hemisphere,
    pub points: u32,
    pub lamp_monitor: Option<f64>,
    pub run_id: Option<i64>,
    pub samples: Vec<StoredSample>,
}

fn hemisphere_from(s: &str) -> Hemisphere {
    if s == "transmission" {
        Hemisphere::Transmission
    } else {
        Hemisphere::Reflection
    }
}

/// The columns of a [`SegmentRecord`]; a macro so SQL stays a static string.
macro_rules! select_segments {
    () => {
        "SELECT seg_index, block, pass, incident_theta, incident_phi, hemisphere, points,
                lamp_monitor, run_id, samples
             FROM segments"
    };
}

fn segment_from_row(scan: i64, r: &sqlx::any::AnyRow) -> Result<SegmentRecord, StoreError> {
    let seg_index = r.try_get::<i64, _>("seg_index")?.max(0) as u32;
    let blob: Vec<u8> = r.try_get("samples")?;
    let samples = codec::decode(&blob).map_err(|source| StoreError::Codec {
        scan,
        segment: seg_index,
        source,
    })?;
    let hemi: String = r.try_get("hemisphere")?;
    Ok(SegmentRecord {
        seg_index,
        block: r.try_get::<i64, _>("block")?.max(0) as u32,
        pass: r.try_get("pass")?,
        incident: Angles::new(r.try_get("incident_theta")?, r.try_get("incident_phi")?),
        hemisphere: hemisphere_from(&hemi),
        points: r.try_get::<i64, _>("points")?.max(0) as u32,
        lamp_monitor: r.try_get("lamp_monitor")?,
        run_id: r.try_get("run_id")?,
        samples,
    })
}

impl Store {
    /// Commits one segment with its samples and advances the scan's progress, atomically.
    /// A segment that is already stored is refused (a resumed run must never duplicate one).
    pub async fn commit_segment(
        &self,
        scan: i64,
        run: Option<i64>,
        seg: &SegmentRow,
        samples: &[StoredSample],
    ) -> Result<(), StoreError> {
        let blob = codec::encode(samples);
        let mut tx = self.begin_write().await?;
        let res = sqlx::query(
            "INSERT INTO segments (scan_id, seg_index, block, pass, incident_theta, incident_phi,
                hemisphere, det_theta, det_phi_from, det_phi_to, points, n_samples, lamp_monitor, run_id, samples)
             VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9, $10, $11, $12, $13, $14, $15)",
        )
        .bind(scan)
        .bind(seg.seg_index as i64)
        .bind(seg.block as i64)
        .bind(seg.pass)
        .bind(seg.incident.theta)
        .bind(seg.incident.phi)
        .bind(seg.hemisphere.as_str())
        .bind(seg.det_theta)
        .bind(seg.det_phi_from)
        .bind(seg.det_phi_to)
        .bind(seg.points as i64)
        .bind(samples.len() as i64)
        .bind(seg.lamp_monitor)
        .bind(run)
        .bind(blob)
        .execute(&mut *tx)
        .await;
        if let Err(e) = res {
            if let Some(db) = e.as_database_error() {
                if db.is_unique_violation() {
                    return Err(StoreError::DuplicateSegment {
                        scan,
                        segment: seg.seg_index,
                    });
                }
            }
            return Err(e.into());
        }
        let n = sqlx::query(self.sql(
            "UPDATE scans SET done_samples = done_samples + $1,
                updated_at = {now} WHERE id = $2",
        ))
        .bind(samples.len() as i64)
        .bind(scan)
        .execute(&mut *tx)
        .await?
        .rows_affected();
        if n == 0 {
            return Err(StoreError::NoScan(scan));
        }
        self.announce(&mut tx, super::notify::Topic::Scan, scan)
            .await?;
        tx.commit().await?;
        Ok(())
    }

    /// Bytes of a scan's stored sample blobs (what the scan costs on disk, before indexes).
    pub async fn stored_blob_bytes(&self, scan: i64) -> Result<u64, StoreError> {
        let n: i64 = sqlx::query_scalar(
            "SELECT CAST(COALESCE(SUM(length(samples)), 0) AS BIGINT) FROM segments WHERE scan_id = $1",
        )
        .bind(scan)
        .fetch_one(&self.pool)
        .await?;
        Ok(n.max(0) as u64)
    }

    /// When each segment of a scan was committed: (index, samples, seconds since the Unix
    /// epoch), in order. The API benchmark reads the acquisition's pace from it.
    pub async fn segment_commit_times(
        &self,
        scan: i64,
    ) -> Result<Vec<(i64, i64, f64)>, StoreError> {
        let rows: Vec<(i64, i64, String)> = sqlx::query_as(
            "SELECT seg_index, n_samples, committed_at FROM segments WHERE scan_id = $1 ORDER BY seg_index",
        )
        .bind(scan)
        .fetch_all(&self.pool)
        .await?;
        Ok(rows
            .into_iter()
            .filter_map(|(i, n, at)| Some((i, n, unix_seconds(&at)?)))
            .collect())
    }

    /// Indices of the committed segments of a scan, ascending: the resume point.
    pub async fn committed_segments(&self, scan: i64) -> Result<Vec<u32>, StoreError> {
        let v: Vec<i64> = sqlx::query_scalar(
            "SELECT seg_index FROM segments WHERE scan_id = $1 ORDER BY seg_index",
        )
        .bind(scan)
        .fetch_all(&self.pool)
        .await?;
        Ok(v.into_iter().map(|i| i.max(0) as u32).collect())
    }

    /// Segments of a scan with their samples, in segment order; `block` restricts to one block.
    pub async fn segments(
        &self,
        scan: i64,
        block: Option<u32>,
    ) -> Result<Vec<SegmentRecord>, StoreError> {
        let rows = sqlx::query(concat!(
            select_segments!(),
            " WHERE scan_id = $1 AND ($2 IS NULL OR block = $3) ORDER BY seg_index"
        ))
        .bind(scan)
        .bind(block.map(i64::from))
        .bind(block.map(i64::from))
        .fetch_all(&self.pool)
        .await?;
        rows.iter().map(|r| segment_from_row(scan, r)).collect()
    }

    /// At most `limit` segments of a scan from segment index `from` on, with their samples, in
    /// segment order (a page of a live view).
    pub async fn segments_from(
        &self,
        scan: i64,
        from: u32,
        limit: i64,
    ) -> Result<Vec<SegmentRecord>, StoreError> {
        let rows = sqlx::query(concat!(
            select_segments!(),
            " WHERE scan_id = $1 AND seg_index >= $2 ORDER BY seg_index LIMIT $3"
        ))
        .bind(scan)
        .bind(i64::from(from))
        .bind(limit)
        .fetch_all(&self.pool)
        .await?;
        rows.iter().map(|r| segment_from_row(scan, r)).collect()
    }

    /// Whether a scan has a stored segment with index `from` or later.
    pub async fn has_segment_from(&self, scan: i64, from: u32) -> Result<bool, StoreError> {
        let left: Option<i64> = sqlx::query_scalar(
            "SELECT seg_index FROM segments WHERE scan_id = $1 AND seg_index >= $2 LIMIT 1",
        )
        .bind(scan)
        .bind(i64::from(from))
        .fetch_optional(&self.pool)
        .await?;
        Ok(left.is_some())
    }

    /// (block, incident, hemisphere) of every stored segment of a scan, in segment order,
    /// without decoding samples.
    pub async fn segment_blocks(
        &self,
        scan: i64,
    ) -> Result<Vec<(u32, Angles, Hemisphere)>, StoreError> {
        let rows = sqlx::query(
            "SELECT block, incident_theta, incident_phi, hemisphere FROM segments
             WHERE scan_id = $1 ORDER BY seg_index",
        )
        .bind(scan)
        .fetch_all(&self.pool)
        .await?;
        let mut out = Vec::with_capacity(rows.len());
        for r in rows {
            let hemi: String = r.try_get("hemisphere")?;
            out.push((
                r.try_get::<i64, _>("block")?.max(0) as u32,
                Angles::new(r.try_get("incident_theta")?, r.try_get("incident_phi")?),
                hemisphere_from(&hemi),
            ));
        }
        Ok(out)
    }

    /// Number of stored samples of a scan (sum over segments).
    pub async fn sample_count(&self, scan: i64) -> Result<u64, StoreError> {
        let n: i64 = sqlx::query_scalar(
            "SELECT CAST(COALESCE(SUM(n_samples), 0) AS BIGINT) FROM segments WHERE scan_id = $1",
        )
        .bind(scan)
        .fetch_one(&self.pool)
        .await?;
        Ok(n.max(0) as u64)
    }
}

/// Seconds since the Unix epoch of a stored timestamp (`2026-12-22T03:14:15.926Z`).
fn unix_seconds(text: &str) -> Option<f64> {
    let (date, time) = text.trim_end_matches('Z').split_once('T')?;
    let mut d = date.splitn(3, '-').map(|x| x.parse::<i64>());
    let (y, m, day) = (d.next()?.ok()?, d.next()?.ok()?, d.next()?.ok()?);
    let mut t = time.splitn(3, ':');
    let (h, min) = (
        t.next()?.parse::<f64>().ok()?,
        t.next()?.parse::<f64>().ok()?,
    );
    let sec = t.next()?.parse::<f64>().ok()?;
    // Days from the civil date (Howard Hinnant's algorithm).
    let y = if m <= 2 { y - 1 } else { y };
    let era = y.div_euclid(400);
    let yoe = y - era * 400;
    let mp = (m + 9) % 12;
    let doy = (153 * mp + 2) / 5 + day - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    let days = era * 146097 + doe - 719468;
    Some(days as f64 * 86400.0 + h * 3600.0 + min * 60.0 + sec)
}

#[cfg(test)]
mod tests {
    use super::super::{NewScan, ScanSource};
    use super::*;

    #[test]
    fn stored_timestamps_read_as_unix_seconds() {
        assert_eq!(unix_seconds("1970-01-01T00:00:00.000Z"), Some(0.0));
        assert_eq!(unix_seconds("2000-03-01T00:00:01.500Z"), Some(951868801.5));
        assert_eq!(
            unix_seconds("2026-12-22T03:14:15.926Z"),
            Some(1_797_909_255.926)
        );
        assert_eq!(unix_seconds("yesterday"), None);
    }

    fn sample(i: u32) -> StoredSample {
        StoredSample {
            seq: i,
            time_s: i as f64 * 1e-3,
            outgoing: Angles::new(10.0, i as f64),
            raw: 1.5,
            range: 2,
            bsdf: 0.3,
            flags: 0,
        }
    }

    #[tokio::test]
    async fn segment_and_progress_commit_together() {
        for t in crate::store::testing::test_stores("segment_and_progress_commit_together").await {
            let s = t.store.clone();
            let scan = s
                .create_scan(&NewScan::plain(
                    "m",
                    ScanSource::Device,
                    "{}",
                    "running",
                    20,
                ))
                .await
                .unwrap();
            let row = SegmentRow {
                seg_index: 0,
                block: 0,
                pass: "coarse",
                incident: Angles::new(0.0, 0.0),
                hemisphere: Hemisphere::Reflection,
                det_theta: Some(10.0),
                det_phi_from: Some(0.0),
                det_phi_to: Some(1.0),
                points: 10,
                lamp_monitor: Some(1.0),
            };
            let samples: Vec<_> = (0..10).map(sample).collect();
            s.commit_segment(scan, None, &row, &samples).await.unwrap();
            // The same segment again is refused and changes nothing.
            let e = s
                .commit_segment(scan, None, &row, &samples)
                .await
                .unwrap_err();
            assert!(
                matches!(e, StoreError::DuplicateSegment { segment: 0, .. }),
                "{e}"
            );
            assert_eq!(s.scan(scan).await.unwrap().done_samples, 10);
            let row1 = SegmentRow {
                seg_index: 1,
                block: 1,
                ..row
            };
            s.commit_segment(scan, None, &row1, &samples[..5])
                .await
                .unwrap();
            assert_eq!(s.committed_segments(scan).await.unwrap(), vec![0, 1]);
            assert_eq!(s.sample_count(scan).await.unwrap(), 15);
            assert_eq!(s.scan(scan).await.unwrap().done_samples, 15);
            let segs = s.segments(scan, Some(1)).await.unwrap();
            assert_eq!(segs.len(), 1);
            assert_eq!(segs[0].samples, samples[..5].to_vec());
            // A segment for a scan that does not exist is refused by the foreign key.
            assert!(s
                .commit_segment(scan + 1, None, &row, &samples)
                .await
                .is_err());
        }
    }
}
