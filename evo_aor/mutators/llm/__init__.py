"""`llm`: the multimodal reflect-and-rewrite mutator (the AOR step) and what it is made of.

- `mutator`: the proposal (evidence in, a child program out, repair rounds) and `make_llm_mutator`;
- `prompting`, `evidence`, `systematic`: the system prompt, what a request shows under each evidence
  preset, and the calibrated systematic-failure test;
- `schema`, `edits`: the `submit_program` answer and its SEARCH/REPLACE edits;
- `types`, `backends/`: requests and replies, and who answers them (the Anthropic API, an inbox of
  files, a replay of an earlier run).
"""
