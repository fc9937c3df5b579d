//! The service table is the one list of services: the docs draw every one of them.

#[test]
fn docs_architecture_lists_every_service_with_its_message() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../docs/architecture.md");
    let doc = std::fs::read_to_string(path).expect("docs/architecture.md");
    let services = flexdamp_runtime::ipc::services();
    assert_eq!(services.len(), 17);
    for s in &services {
        let row = doc
            .lines()
            .find(|l| l.starts_with(&format!("| `{}`", s.name)))
            .unwrap_or_else(|| panic!("docs/architecture.md has no table row for {}", s.name));
        assert!(
            row.contains(s.message),
            "the row of {} does not name its message {}: {row}",
            s.name,
            s.message
        );
        assert_eq!(s.topic, format!("/{}", s.name));
    }
    let mut names: Vec<_> = services.iter().map(|s| s.name).collect();
    names.sort_unstable();
    names.dedup();
    assert_eq!(
        names.len(),
        services.len(),
        "a service name is defined twice"
    );
}
