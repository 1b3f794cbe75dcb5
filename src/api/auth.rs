//! Bearer tokens → tenants.
//!
//! Tokens are kept only as SHA-256 digests, looked up in a map, so a token is never
//! compared byte by byte (no timing signal) and never held in plain text after startup.

use std::collections::HashMap;

use axum::extract::FromRequestParts;
use axum::http::header;
use axum::http::request::Parts;
use secrecy::{ExposeSecret as _, SecretString};
use sha2::{Digest as _, Sha256};

use super::{ApiError, AppState};

/// The token table.
#[derive(Debug, Clone, Default)]
pub struct Auth {
    tenants: HashMap<[u8; 32], String>,
}

fn digest(token: &str) -> [u8; 32] {
    Sha256::digest(token.as_bytes()).into()
}

impl Auth {
    /// A table from `(tenant, token)` pairs.
    #[must_use]
    pub fn new(tokens: &[(String, SecretString)]) -> Self {
        let tenants = tokens
            .iter()
            .map(|(tenant, token)| (digest(token.expose_secret()), tenant.clone()))
            .collect();
        Self { tenants }
    }

    /// The tenant of `token`.
    #[must_use]
    pub fn tenant_of(&self, token: &str) -> Option<&str> {
        self.tenants.get(&digest(token)).map(String::as_str)
    }
}

/// The authenticated caller's tenant.
#[derive(Debug, Clone)]
pub struct Tenant(pub String);

impl FromRequestParts<AppState> for Tenant {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &AppState) -> Result<Self, ApiError> {
        let value = parts
            .headers
            .get(header::AUTHORIZATION)
            .ok_or_else(|| ApiError::Unauthorized("send Authorization: Bearer <token>".into()))?;
        let token = value
            .to_str()
            .ok()
            .and_then(|v| v.strip_prefix("Bearer ").or_else(|| v.strip_prefix("bearer ")))
            .map(str::trim)
            .ok_or_else(|| {
                ApiError::Unauthorized("the Authorization header must be Bearer <token>".into())
            })?;
        state
            .auth
            .tenant_of(token)
            .map(|t| Tenant(t.to_owned()))
            .ok_or_else(|| ApiError::Unauthorized("the bearer token is not valid".into()))
    }
}
