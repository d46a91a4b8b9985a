//! The store's tables as data: every column with its type family, in the order rows must be
//! copied (parents before children). One description serves three things that must agree:
//! `db copy` (which columns to move), the content checksums that prove a copy identical, and
//! the test that holds the SQLite and PostgreSQL migrations in step.

use super::{Store, StoreError};
use sha2::{Digest, Sha256};
use sqlx::Row;

/// A column's type family, as both databases store it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ColType {
    /// SQLite INTEGER, PostgreSQL BIGINT.
    Int,
    /// SQLite REAL, PostgreSQL DOUBLE PRECISION.
    Real,
    /// TEXT in both (timestamps and JSON included).
    Text,
    /// SQLite BLOB, PostgreSQL BYTEA.
    Blob,
}

/// One column: name, type family, and whether it may be NULL.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Column {
    pub name: &'static str,
    pub ty: ColType,
    pub nullable: bool,
}

/// One table.
#[derive(Clone, Copy, Debug)]
pub struct Table {
    pub name: &'static str,
    /// The primary key's columns, which order the rows.
    pub key: &'static [&'static str],
    /// Whether `id` is generated (an identity column on PostgreSQL, whose sequence a copy
    /// must move past the copied ids).
    pub identity: bool,
    pub columns: &'static [Column],
}

const fn c(name: &'static str, ty: ColType, nullable: bool) -> Column {
    Column { name, ty, nullable }
}

use ColType::{Blob, Int, Real, Text};

/// Every table goniod keeps, parents first.
pub const TABLES: &[Table] = &[
    Table {
        name: "materials",
        key: &["id"],
        identity: true,
        columns: &[
            c("id", Int, false),
            c("name", Text, false),
            c("description", Text, true),
            c("created_at", Text, false),
        ],
    },
    Table {
        name: "scans",
        key: &["id"],
        identity: true,
        columns: &[
            c("id", Int, false),
            c("material_id", Int, false),
            c("source", Text, false),
            c("plan_json", Text, false),
            c("state", Text, false),
            c("state_reason", Text, true),
            c("total_samples", Int, false),
            c("done_samples", Int, false),
            c("goniod_version", Text, false),
            c("git_hash", Text, false),
            c("config_hash", Text, true),
            c("device_json", Text, true),
            c("device_firmware", Text, true),
            c("operator", Text, true),
            c("calibration_json", Text, true),
            c("seed", Int, true),
            c("created_at", Text, false),
            c("started_at", Text, true),
            c("finished_at", Text, true),
            c("updated_at", Text, false),
            c("units", Text, false),
            c("import_calibration_json", Text, true),
            c("content_hash", Text, true),
            c("instrument", Text, true),
        ],
    },
    Table {
        name: "runs",
        key: &["id"],
        identity: true,
        columns: &[
            c("id", Int, false),
            c("scan_id", Int, false),
            c("reason", Text, false),
            c("device_json", Text, true),
            c("started_at", Text, false),
            c("ended_at", Text, true),
            c("end_state", Text, true),
            c("end_reason", Text, true),
            c("operator", Text, true),
        ],
    },
    Table {
        name: "segments",
        key: &["scan_id", "seg_index"],
        identity: false,
        columns: &[
            c("scan_id", Int, false),
            c("seg_index", Int, false),
            c("block", Int, false),
            c("pass", Text, false),
            c("incident_theta", Real, false),
            c("incident_phi", Real, false),
            c("hemisphere", Text, false),
            c("det_theta", Real, true),
            c("det_phi_from", Real, true),
            c("det_phi_to", Real, true),
            c("points", Int, false),
            c("n_samples", Int, false),
            c("lamp_monitor", Real, true),
            c("run_id", Int, true),
            c("samples", Blob, false),
            c("committed_at", Text, false),
        ],
    },
    Table {
        name: "interruptions",
        key: &["id"],
        identity: true,
        columns: &[
            c("id", Int, false),
            c("scan_id", Int, false),
            c("run_id", Int, true),
            c("kind", Text, false),
            c("seg_index", Int, true),
            c("message", Text, false),
            c("started_at", Text, false),
            c("ended_at", Text, true),
        ],
    },
    Table {
        name: "models",
        key: &["id"],
        identity: true,
        columns: &[
            c("id", Int, false),
            c("kind", Text, false),
            c("scan_ids_json", Text, false),
            c("params_json", Text, true),
            c("summary_json", Text, true),
            c("xml", Blob, true),
            c("metrics_json", Text, true),
            c("bytes", Int, true),
            c("seconds", Real, true),
            c("goniod_version", Text, false),
            c("git_hash", Text, false),
            c("config_hash", Text, true),
            c("created_at", Text, false),
            c("units", Text, false),
        ],
    },
    Table {
        name: "model_scans",
        key: &["model_id", "scan_id"],
        identity: false,
        columns: &[c("model_id", Int, false), c("scan_id", Int, false)],
    },
    Table {
        name: "report_files",
        key: &["model_id", "name"],
        identity: false,
        columns: &[
            c("model_id", Int, false),
            c("name", Text, false),
            c("content_type", Text, false),
            c("body", Blob, false),
        ],
    },
    Table {
        name: "jobs",
        key: &["id"],
        identity: true,
        columns: &[
            c("id", Int, false),
            c("kind", Text, false),
            c("scan_ids_json", Text, false),
            c("options_json", Text, false),
            c("state", Text, false),
            c("lease_owner", Text, true),
            c("lease_expires_at", Text, true),
            c("attempts", Int, false),
            c("last_error", Text, true),
            c("progress_json", Text, true),
            c("model_id", Int, true),
            c("created_at", Text, false),
            c("updated_at", Text, false),
            c("not_before", Text, true),
            c("max_attempts", Int, false),
            c("progress", Real, false),
            c("started_at", Text, true),
            c("finished_at", Text, true),
            c("lease_token", Int, false),
        ],
    },
];

/// One value of a row, as the copy moves it and the checksum hashes it.
#[derive(Clone, Debug, PartialEq)]
pub enum Value {
    Null,
    Int(i64),
    Real(f64),
    Text(String),
    Blob(Vec<u8>),
}

impl Value {
    /// Reads column `i` of `row` as `ty`.
    pub fn read(row: &sqlx::any::AnyRow, i: usize, ty: ColType) -> Result<Value, sqlx::Error> {
        Ok(match ty {
            ColType::Int => row
                .try_get::<Option<i64>, _>(i)?
                .map_or(Value::Null, Value::Int),
            ColType::Real => row
                .try_get::<Option<f64>, _>(i)?
                .map_or(Value::Null, Value::Real),
            ColType::Text => row
                .try_get::<Option<String>, _>(i)?
                .map_or(Value::Null, Value::Text),
            ColType::Blob => row
                .try_get::<Option<Vec<u8>>, _>(i)?
                .map_or(Value::Null, Value::Blob),
        })
    }

    /// Feeds the value into a hash, tagged and length-prefixed so no two rows collide by
    /// concatenation; a real is hashed by its bits.
    fn hash(&self, h: &mut Sha256) {
        match self {
            Value::Null => h.update([0u8]),
            Value::Int(v) => {
                h.update([1u8]);
                h.update(v.to_le_bytes());
            }
            Value::Real(v) => {
                h.update([2u8]);
                h.update(v.to_bits().to_le_bytes());
            }
            Value::Text(s) => {
                h.update([3u8]);
                h.update((s.len() as u64).to_le_bytes());
                h.update(s.as_bytes());
            }
            Value::Blob(b) => {
                h.update([4u8]);
                h.update((b.len() as u64).to_le_bytes());
                h.update(b);
            }
        }
    }
}

/// A table's row count and content hash.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize)]
pub struct TableSum {
    pub table: &'static str,
    pub rows: u64,
    /// SHA-256 (hex) over every row in key order, every column of [`TABLES`].
    pub sha256: String,
}

/// `SELECT` of every column of `t`, in key order, for rows after a key (keyset paging: no
/// OFFSET, so each batch costs the same however far the copy is).
pub(crate) fn select_after(t: &Table, first: bool, limit: usize) -> String {
    let cols: Vec<&str> = t.columns.iter().map(|c| c.name).collect();
    let key = t.key.join(", ");
    let filter = if first {
        String::new()
    } else {
        let marks: Vec<String> = (1..=t.key.len()).map(|i| format!("${i}")).collect();
        if t.key.len() == 1 {
            format!(" WHERE {key} > {}", marks[0])
        } else {
            format!(" WHERE ({key}) > ({})", marks.join(", "))
        }
    };
    format!(
        "SELECT {} FROM {}{filter} ORDER BY {key} LIMIT {limit}",
        cols.join(", "),
        t.name
    )
}

/// Rows read per batch by checksums and copies: blobs of segments are up to a few hundred kB.
pub(crate) const BATCH: usize = 200;

impl Store {
    /// Counts and content hashes of every table (see [`TableSum`]).
    pub async fn checksums(&self) -> Result<Vec<TableSum>, StoreError> {
        let mut out = Vec::with_capacity(TABLES.len());
        for t in TABLES {
            let mut h = Sha256::new();
            let mut rows = 0u64;
            let mut last: Option<Vec<Value>> = None;
            loop {
                let batch = self.read_batch(t, last.as_deref()).await?;
                for row in &batch {
                    for v in row {
                        v.hash(&mut h);
                    }
                }
                rows += batch.len() as u64;
                match batch.last() {
                    Some(r) if batch.len() == BATCH => last = Some(key_of(t, r)),
                    _ => break,
                }
            }
            out.push(TableSum {
                table: t.name,
                rows,
                sha256: hex(&h.finalize()),
            });
        }
        Ok(out)
    }

    /// One batch of `t`'s rows after key `after` (from the start when `None`).
    pub(crate) async fn read_batch(
        &self,
        t: &Table,
        after: Option<&[Value]>,
    ) -> Result<Vec<Vec<Value>>, StoreError> {
        let sql = select_after(t, after.is_none(), BATCH);
        let mut q = sqlx::query(sqlx::AssertSqlSafe(sql));
        for (v, k) in after.unwrap_or(&[]).iter().zip(t.key) {
            q = bind(q, v, key_type(t, k));
        }
        let rows = q.fetch_all(&self.pool).await?;
        rows.iter()
            .map(|r| {
                t.columns
                    .iter()
                    .enumerate()
                    .map(|(i, c)| Value::read(r, i, c.ty))
                    .collect::<Result<Vec<_>, _>>()
            })
            .collect::<Result<Vec<_>, _>>()
            .map_err(StoreError::from)
    }
}

/// The key columns' values of a row of `t`.
pub(crate) fn key_of(t: &Table, row: &[Value]) -> Vec<Value> {
    t.key
        .iter()
        .filter_map(|k| t.columns.iter().position(|c| c.name == *k))
        .filter_map(|i| row.get(i).cloned())
        .collect()
}

/// Binds one value of a column of type `ty` to a query (a NULL keeps the column's type, which
/// PostgreSQL checks).
pub(crate) fn bind<'q>(
    q: sqlx::query::Query<'q, sqlx::Any, sqlx::any::AnyArguments>,
    v: &Value,
    ty: ColType,
) -> sqlx::query::Query<'q, sqlx::Any, sqlx::any::AnyArguments> {
    match v {
        Value::Null => match ty {
            ColType::Int => q.bind(None::<i64>),
            ColType::Real => q.bind(None::<f64>),
            ColType::Text => q.bind(None::<String>),
            ColType::Blob => q.bind(None::<Vec<u8>>),
        },
        Value::Int(x) => q.bind(*x),
        Value::Real(x) => q.bind(*x),
        Value::Text(s) => q.bind(s.clone()),
        Value::Blob(b) => q.bind(b.clone()),
    }
}

fn key_type(t: &Table, key: &str) -> ColType {
    t.columns
        .iter()
        .find(|c| c.name == key)
        .map_or(ColType::Int, |c| c.ty)
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::store::testing::test_stores;
    use crate::store::Backend;

    /// A database's own description of a table: (column, type family, nullable), by name.
    async fn described(store: &Store, table: &str) -> Vec<(String, ColType, bool)> {
        let mut out: Vec<(String, ColType, bool)> = match store.backend() {
            Backend::Sqlite => {
                let sql =
                    format!("SELECT name, type, \"notnull\", pk FROM pragma_table_info('{table}')");
                let rows = sqlx::query(sqlx::AssertSqlSafe(sql))
                    .fetch_all(store.pool())
                    .await
                    .unwrap();
                rows.iter()
                    .map(|r| {
                        let ty: String = r.try_get(1).unwrap();
                        let notnull: i64 = r.try_get(2).unwrap();
                        let pk: i64 = r.try_get(3).unwrap();
                        let family = match ty.to_ascii_uppercase().as_str() {
                            "INTEGER" => ColType::Int,
                            "REAL" => ColType::Real,
                            "TEXT" => ColType::Text,
                            "BLOB" => ColType::Blob,
                            other => panic!("{table}: SQLite type {other}"),
                        };
                        // SQLite's INTEGER PRIMARY KEY is never NULL, whatever it declares.
                        (r.try_get(0).unwrap(), family, notnull == 0 && pk == 0)
                    })
                    .collect()
            }
            Backend::Postgres => {
                let rows = sqlx::query(
                    "SELECT column_name::text, data_type::text, is_nullable::text
                     FROM information_schema.columns
                     WHERE table_schema = current_schema() AND table_name = $1",
                )
                .bind(table)
                .fetch_all(store.pool())
                .await
                .unwrap();
                rows.iter()
                    .map(|r| {
                        let ty: String = r.try_get(1).unwrap();
                        let family = match ty.as_str() {
                            "bigint" => ColType::Int,
                            "double precision" => ColType::Real,
                            "text" => ColType::Text,
                            "bytea" => ColType::Blob,
                            other => panic!("{table}: PostgreSQL type {other}"),
                        };
                        let nullable: String = r.try_get(2).unwrap();
                        (r.try_get(0).unwrap(), family, nullable == "YES")
                    })
                    .collect()
            }
        };
        out.sort_by(|a, b| a.0.cmp(&b.0));
        out
    }

    async fn tables(store: &Store) -> Vec<String> {
        let sql = match store.backend() {
            Backend::Sqlite => {
                "SELECT name FROM sqlite_master WHERE type = 'table' AND name NOT LIKE 'sqlite_%' AND name NOT LIKE '_sqlx%'"
            }
            Backend::Postgres => {
                "SELECT table_name::text FROM information_schema.tables
                 WHERE table_schema = current_schema() AND table_name NOT LIKE '_sqlx%'"
            }
        };
        let mut v: Vec<String> = sqlx::query_scalar(sql)
            .fetch_all(store.pool())
            .await
            .unwrap();
        v.sort();
        v
    }

    #[tokio::test]
    async fn both_migrations_make_the_schema_the_store_describes() {
        let stores = test_stores("schema_parity").await;
        let mut expected_tables: Vec<String> = TABLES.iter().map(|t| t.name.to_string()).collect();
        expected_tables.sort();
        for t in &stores {
            let s = &t.store;
            assert_eq!(tables(s).await, expected_tables, "{:?}", s.backend());
            for table in TABLES {
                let mut want: Vec<(String, ColType, bool)> = table
                    .columns
                    .iter()
                    .map(|c| (c.name.to_string(), c.ty, c.nullable))
                    .collect();
                want.sort_by(|a, b| a.0.cmp(&b.0));
                assert_eq!(
                    described(s, table.name).await,
                    want,
                    "{:?}: table {}",
                    s.backend(),
                    table.name
                );
            }
        }
    }
}
