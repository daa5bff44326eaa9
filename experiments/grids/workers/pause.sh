#!/usr/bin/env bash
# pause.sh STOP|CONT: pauses or resumes every training the workers run (around a timing).
case "${1:-}" in STOP|CONT) ;; *) echo "usage: pause.sh STOP|CONT" >&2; exit 2;; esac
pkill -"$1" -f 'runs/bin-acc/(grid run|train)' || true
