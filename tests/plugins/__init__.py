"""Skill-part extensions used by the tests: each is one module plus its proto message."""
