//! System tests live in tests/system.rs.
