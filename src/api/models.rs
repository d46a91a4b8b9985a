//! Models: what the fits produced, with their errors, size, time and provenance.

use super::error::{ApiError, ApiPath};
use super::scans::parse_id;
use super::AppState;
pub use crate::store::ModelView;
use axum::extract::State;
use axum::http::header;
use axum::response::{IntoResponse, Response};
use axum::Json;

#[utoipa::path(get, path = "/api/models", tag = "models", responses((status = 200, body = [ModelView])))]
pub async fn list(State(state): State<AppState>) -> Result<Json<Vec<ModelView>>, ApiError> {
    let v = state
        .store
        .model_views()
        .await
        .map_err(ApiError::from_store)?;
    Ok(Json(v))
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
