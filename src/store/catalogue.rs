//! The database read as one catalogue: scans and models filtered by instrument, material,
//! kind, state and creation time, a page at a time, whichever daemon measured or fitted them.

use super::models::{view_from_row, ModelView};
use super::scans::{scan_from_row, ScanRecord, SCAN_COLUMNS};
use super::{Store, StoreError};
use serde::Deserialize;
use sqlx::Row;

/// Most rows one page may hold.
pub const MAX_PAGE: u32 = 1000;
/// Rows per page when the caller names no limit.
pub const DEFAULT_PAGE: u32 = 500;

/// Which scans to list. Every field narrows the list; none lists every scan.
#[derive(Clone, Debug, Default, Deserialize, utoipa::IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct ScanFilter {
    /// The instrument that measured the scan (`[device] instrument`).
    pub instrument: Option<String>,
    /// The material's name.
    pub material: Option<String>,
    /// The scan's state (`queued`, `running`, `paused`, `done`, ...).
    pub state: Option<String>,
    /// Only scans created at or after this time (RFC 3339 UTC, e.g. `2026-12-01T00:00:00Z`).
    pub created_after: Option<String>,
    /// Only scans created before this time.
    pub created_before: Option<String>,
    /// Rows per page, 1..=1000 (default 500).
    pub limit: Option<u32>,
    /// Rows to skip (default 0).
    pub offset: Option<u64>,
}

/// Which models to list.
#[derive(Clone, Debug, Default, Deserialize, utoipa::IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct ModelFilter {
    /// Models fitted from a scan of this instrument.
    pub instrument: Option<String>,
    /// Models fitted from a scan of this material.
    pub material: Option<String>,
    /// `walter`, `ward` or `compare`.
    pub kind: Option<String>,
    /// Only models created at or after this time (RFC 3339 UTC).
    pub created_after: Option<String>,
    /// Only models created before this time.
    pub created_before: Option<String>,
    /// Rows per page, 1..=1000 (default 500).
    pub limit: Option<u32>,
    /// Rows to skip (default 0).
    pub offset: Option<u64>,
}

/// One page of a listing, and how many rows the whole filter matches.
#[derive(Clone, Debug)]
pub struct Page<T> {
    pub items: Vec<T>,
    pub total: u64,
    pub limit: u32,
    pub offset: u64,
}

/// A bad filter value, naming the parameter.
#[derive(Debug, thiserror::Error)]
#[error("query.{field}: {message}")]
pub struct FilterError {
    pub field: &'static str,
    pub message: String,
}

/// A WHERE clause being built, with its numbered parameters (all text).
#[derive(Default)]
struct Where {
    clauses: Vec<String>,
    binds: Vec<String>,
}

impl Where {
    fn push(&mut self, template: &str, value: &str) {
        self.binds.push(value.to_string());
        let mark = format!("${}", self.binds.len());
        self.clauses.push(template.replace('?', &mark));
    }

    fn sql(&self) -> String {
        if self.clauses.is_empty() {
            String::new()
        } else {
            format!(" WHERE {}", self.clauses.join(" AND "))
        }
    }
}

fn page_bounds(limit: Option<u32>, offset: Option<u64>) -> Result<(u32, u64), FilterError> {
    let limit = limit.unwrap_or(DEFAULT_PAGE);
    if limit == 0 || limit > MAX_PAGE {
        return Err(FilterError {
            field: "limit",
            message: format!("must be 1..={MAX_PAGE}, got {limit}"),
        });
    }
    let offset = offset.unwrap_or(0);
    if offset > i64::MAX as u64 {
        return Err(FilterError {
            field: "offset",
            message: "too large".into(),
        });
    }
    Ok((limit, offset))
}

/// A creation-time bound: the stored timestamps are UTC ISO-8601 text, so a bound compares as
/// text once it has their form; anything else is refused rather than compared wrongly.
fn time_bound(field: &'static str, v: &str) -> Result<String, FilterError> {
    let t = v.trim();
    let ok = t.len() >= 10
        && t.is_char_boundary(10)
        && t[..10].bytes().enumerate().all(|(i, b)| {
            if i == 4 || i == 7 {
                b == b'-'
            } else {
                b.is_ascii_digit()
            }
        })
        && t[10..]
            .bytes()
            .all(|b| b.is_ascii_digit() || matches!(b, b'T' | b':' | b'.' | b'Z'));
    if !ok || (t.len() > 10 && !t.ends_with('Z') && t.len() > 19) {
        return Err(FilterError {
            field,
            message: format!("must be a UTC time like 2026-12-01T00:00:00Z, got {v:?}"),
        });
    }
    Ok(t.trim_end_matches('Z').to_string())
}

fn text_value(field: &'static str, v: &str) -> Result<(), FilterError> {
    if v.len() > 256 || v.chars().any(|c| c.is_control()) {
        return Err(FilterError {
            field,
            message: "must be at most 256 printable characters".into(),
        });
    }
    Ok(())
}

impl Store {
    /// One page of the scans `f` selects, oldest first.
    pub async fn scan_page(&self, f: &ScanFilter) -> Result<Page<ScanRecord>, StoreFilterError> {
        let (limit, offset) = page_bounds(f.limit, f.offset)?;
        let mut w = Where::default();
        if let Some(v) = &f.instrument {
            text_value("instrument", v)?;
            w.push("s.instrument = ?", v);
        }
        if let Some(v) = &f.material {
            text_value("material", v)?;
            w.push("m.name = ?", v);
        }
        if let Some(v) = &f.state {
            text_value("state", v)?;
            w.push("s.state = ?", v);
        }
        if let Some(v) = &f.created_after {
            w.push("s.created_at >= ?", &time_bound("created_after", v)?);
        }
        if let Some(v) = &f.created_before {
            w.push("s.created_at < ?", &time_bound("created_before", v)?);
        }
        let from = format!(
            "FROM scans s JOIN materials m ON m.id = s.material_id{}",
            w.sql()
        );
        let total = self.count(&format!("SELECT COUNT(*) {from}"), &w).await?;
        let sql =
            format!("SELECT {SCAN_COLUMNS} {from} ORDER BY s.id LIMIT {limit} OFFSET {offset}");
        let mut q = sqlx::query(sqlx::AssertSqlSafe(sql));
        for b in &w.binds {
            q = q.bind(b.clone());
        }
        let rows = q.fetch_all(&self.pool).await.map_err(StoreError::from)?;
        let items = rows
            .iter()
            .map(scan_from_row)
            .collect::<Result<Vec<_>, _>>()
            .map_err(StoreError::from)?;
        Ok(Page {
            items,
            total,
            limit,
            offset,
        })
    }

    /// One page of the models `f` selects, oldest first, each with the instruments, materials
    /// and calibrations of its scans in its provenance.
    pub async fn model_page(&self, f: &ModelFilter) -> Result<Page<ModelView>, StoreFilterError> {
        let (limit, offset) = page_bounds(f.limit, f.offset)?;
        let mut w = Where::default();
        if let Some(v) = &f.kind {
            text_value("kind", v)?;
            w.push("m.kind = ?", v);
        }
        if let Some(v) = &f.instrument {
            text_value("instrument", v)?;
            w.push(
                "EXISTS (SELECT 1 FROM model_scans ms JOIN scans s ON s.id = ms.scan_id
                    WHERE ms.model_id = m.id AND s.instrument = ?)",
                v,
            );
        }
        if let Some(v) = &f.material {
            text_value("material", v)?;
            w.push(
                "EXISTS (SELECT 1 FROM model_scans ms JOIN scans s ON s.id = ms.scan_id
                    JOIN materials mt ON mt.id = s.material_id
                    WHERE ms.model_id = m.id AND mt.name = ?)",
                v,
            );
        }
        if let Some(v) = &f.created_after {
            w.push("m.created_at >= ?", &time_bound("created_after", v)?);
        }
        if let Some(v) = &f.created_before {
            w.push("m.created_at < ?", &time_bound("created_before", v)?);
        }
        let filter = w.sql();
        let total = self
            .count(&format!("SELECT COUNT(*) FROM models m{filter}"), &w)
            .await?;
        let sql = format!(
            "{}{filter} ORDER BY m.id LIMIT {limit} OFFSET {offset}",
            super::models::SELECT_MODELS
        );
        let mut q = sqlx::query(sqlx::AssertSqlSafe(sql));
        for b in &w.binds {
            q = q.bind(b.clone());
        }
        let rows = q.fetch_all(&self.pool).await.map_err(StoreError::from)?;
        let mut items = rows
            .iter()
            .map(view_from_row)
            .collect::<Result<Vec<_>, _>>()
            .map_err(StoreError::from)?;
        self.add_scan_provenance(&mut items).await?;
        Ok(Page {
            items,
            total,
            limit,
            offset,
        })
    }

    /// Adds each model's scans' instruments, materials and calibrations to its provenance.
    pub(crate) async fn add_scan_provenance(
        &self,
        models: &mut [ModelView],
    ) -> Result<(), StoreError> {
        if models.is_empty() {
            return Ok(());
        }
        let marks: Vec<String> = (1..=models.len()).map(|i| format!("${i}")).collect();
        let sql = format!(
            "SELECT ms.model_id, s.id AS scan_id, s.instrument, mt.name AS material,
                s.calibration_json, s.import_calibration_json, s.units
             FROM model_scans ms JOIN scans s ON s.id = ms.scan_id
             JOIN materials mt ON mt.id = s.material_id
             WHERE ms.model_id IN ({}) ORDER BY ms.model_id, s.id",
            marks.join(", ")
        );
        let mut q = sqlx::query(sqlx::AssertSqlSafe(sql));
        for m in models.iter() {
            q = q.bind(m.id);
        }
        let rows = q.fetch_all(&self.pool).await?;
        for m in models.iter_mut() {
            let mut instruments: Vec<String> = Vec::new();
            let mut materials: Vec<String> = Vec::new();
            let mut calibrations = serde_json::Map::new();
            for r in rows
                .iter()
                .filter(|r| r.try_get::<i64, _>(0).ok() == Some(m.id))
            {
                let scan: i64 = r.try_get("scan_id")?;
                if let Some(i) = r.try_get::<Option<String>, _>("instrument")? {
                    if !instruments.contains(&i) {
                        instruments.push(i);
                    }
                }
                let mat: String = r.try_get("material")?;
                if !materials.contains(&mat) {
                    materials.push(mat);
                }
                let parse = |c: Option<String>| {
                    c.and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
                };
                calibrations.insert(
                    scan.to_string(),
                    serde_json::json!({
                        "detector": parse(r.try_get("calibration_json")?),
                        "import": parse(r.try_get("import_calibration_json")?),
                        "units": r.try_get::<String, _>("units")?,
                    }),
                );
            }
            if let Some(p) = m.provenance.as_object_mut() {
                p.insert("instruments".into(), serde_json::json!(instruments));
                p.insert("materials".into(), serde_json::json!(materials));
                p.insert(
                    "calibrations".into(),
                    serde_json::Value::Object(calibrations),
                );
            }
        }
        Ok(())
    }

    async fn count(&self, sql: &str, w: &Where) -> Result<u64, StoreError> {
        let mut q = sqlx::query_scalar::<_, i64>(sqlx::AssertSqlSafe(sql.to_string()));
        for b in &w.binds {
            q = q.bind(b.clone());
        }
        Ok(q.fetch_one(&self.pool).await?.max(0) as u64)
    }
}

/// A listing refused: a bad filter, or the store failed.
#[derive(Debug, thiserror::Error)]
pub enum StoreFilterError {
    #[error(transparent)]
    Filter(#[from] FilterError),
    #[error(transparent)]
    Store(#[from] StoreError),
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn time_bounds_take_the_stored_form_only() {
        assert_eq!(
            time_bound("t", "2026-12-01T00:00:00Z").unwrap(),
            "2026-12-01T00:00:00"
        );
        assert_eq!(time_bound("t", "2026-12-01").unwrap(), "2026-12-01");
        for bad in [
            "yesterday",
            "2026-12-01 00:00",
            "2026-12-01T00:00:00+02:00",
            "'; DROP",
        ] {
            assert!(time_bound("t", bad).is_err(), "{bad}");
        }
        assert!(page_bounds(Some(0), None).is_err());
        assert!(page_bounds(Some(1001), None).is_err());
        assert_eq!(page_bounds(None, None).unwrap(), (500, 0));
    }
}
