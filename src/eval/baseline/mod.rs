//! The paper's hand-crafted baselines on the same shards and database as OPAL (issue 13, in
//! progress): so far the Building descriptor and its rotation-invariant match ([`building`]).

pub mod building;
