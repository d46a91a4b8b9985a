//! Models: what the fits produced, with their errors, size, time and provenance.

use super::error::{ApiError, ApiPath, ApiQuery};
use super::scans::parse_id;
use super::AppState;
use crate::store::catalogue::ModelFilter;
pub use crate::store::ModelView;
use axum::extract::State;
use axum::http::header;
use axum::response::{IntoResponse, Response};
use axum::Json;

/// Models of the whole database, whichever daemon or worker fitted them, filtered and a page
/// at a time (oldest first). `X-Total-Count` says how many match; `Link: rel="next"` names
/// the next page while there is one.
#[utoipa::path(get, path = "/api/models", tag = "models", params(ModelFilter),
    responses((status = 200, body = [ModelView],
        headers(("X-Total-Count" = u64, description = "Models the filter matches"),
                ("Link" = String, description = "The next page, rel=\"next\""))),
        (status = 422, body = super::error::ErrorBody)))]
pub async fn list(
    State(state): State<AppState>,
    ApiQuery(f): ApiQuery<ModelFilter>,
) -> Result<Response, ApiError> {
    let page = state
        .store
        .model_page(&f)
        .await
        .map_err(super::scans::filter_error)?;
    let headers = super::scans::page_headers("/api/models", &page, &f_query(&f));
    Ok((headers, Json(page.items)).into_response())
}

/// The filter's own parameters, for the next page's link.
fn f_query(f: &ModelFilter) -> Vec<(&'static str, String)> {
    let mut q = Vec::new();
    for (k, v) in [
        ("instrument", &f.instrument),
        ("material", &f.material),
        ("kind", &f.kind),
        ("created_after", &f.created_after),
        ("created_before", &f.created_before),
    ] {
        if let Some(v) = v {
            q.push((k, v.clone()));
        }
    }
    q
}

#[utoipa::path(get, path = "/api/models/{id}", tag = "models",
    params(("id" = i64, Path, description = "Model id")),
    responses((status = 200, body = ModelView), (status = 404, body = super::error::ErrorBody)))]
pub async fn get(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<String>,
) -> Result<Json<ModelView>, ApiError> {
    let id = parse_id("model", &id)?;
    let v = state
        .store
        .model_view(id)
        .await
        .map_err(ApiError::from_store)?
        .ok_or_else(|| ApiError::NotFound(format!("no model {id}")))?;
    Ok(Json(v))
}

#[utoipa::path(get, path = "/api/models/{id}/xml", tag = "models",
    params(("id" = i64, Path, description = "Model id")),
    responses((status = 200, description = "LBNL XML BSDF", content_type = "application/xml"),
        (status = 404, body = super::error::ErrorBody)))]
pub async fn xml(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<String>,
) -> Result<Response, ApiError> {
    let id = parse_id("model", &id)?;
    let xml = state
        .store
        .model_xml(id)
        .await
        .map_err(ApiError::from_store)?
        .ok_or_else(|| ApiError::NotFound(format!("model {id} has no XML (or does not exist)")))?;
    Ok((
        [
            (header::CONTENT_TYPE, "application/xml".to_string()),
            (
                header::CONTENT_DISPOSITION,
                format!("attachment; filename=\"model-{id}.xml\""),
            ),
        ],
        xml,
    )
        .into_response())
}

/// The routes of models.
pub fn router() -> axum::Router<super::AppState> {
    use axum::routing;
    axum::Router::new()
        .route("/api/models", routing::get(list))
        .route("/api/models/{id}", routing::get(get))
        .route("/api/models/{id}/xml", routing::get(xml))
}
