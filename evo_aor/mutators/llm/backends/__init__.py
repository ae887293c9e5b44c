"""Who answers a request: `anthropic` (the Messages API through the official SDK), `inbox` (any agent
or person, through files), `replay` (the replies recorded in an earlier run)."""
