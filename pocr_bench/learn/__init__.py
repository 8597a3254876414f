"""Learning: policy inputs, policies, the BC loop, the rollout loop, failure attribution, diagnosis."""
