# The paper's DreamerV2 sizes (PEAC Appendix E): the dataclass defaults.
{}
