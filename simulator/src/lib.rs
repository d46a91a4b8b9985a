//! gonio-sim: a simulated pgII gonio-photometer that speaks goniod's serial protocol.
