"""Stage 5, reports: design.md / frontier.md and their figures, from the design stage's results.

Modules:
  design_report    - design.md, the figures, and the design folder written as a whole
  frontier_report  - frontier.json/.md/.png
"""
