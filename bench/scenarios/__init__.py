"""The one scenario registry and its builders: the paper's teams, random teams, real robots."""
