"""The top floor: verbs that run other verbs (demo, launch, report, the benchmark dispatcher and the
end-to-end benches). May import every other room; nothing imports it but the CLI dispatcher and tests."""
