# x_next from h = J^T grad Psi (the paper as read; DESIGN.md 3).
rule: transpose
