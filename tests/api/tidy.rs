//! Tidy: every route of the router is documented in `openapi.yaml`.

#[test]
fn every_route_is_in_openapi_yaml() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("openapi.yaml");
    let spec = std::fs::read_to_string(&path).unwrap();
    assert!(spec.starts_with("openapi: 3.1"), "openapi.yaml must be OpenAPI 3.1");
    for (method, route) in rigtransfer::api::ROUTES {
        let path_line = format!("\n  {route}:\n");
        let at = spec.find(&path_line).unwrap_or_else(|| panic!("openapi.yaml lacks path {route}"));
        let rest = &spec[at + path_line.len()..];
        let block_end = rest.find("\n  /").unwrap_or(rest.len());
        let block = &rest[..block_end];
        assert!(
            block.contains(&format!("\n    {method}:"))
                || block.starts_with(&format!("    {method}:")),
            "openapi.yaml lacks {method} {route}"
        );
    }
}
