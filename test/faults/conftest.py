"""
The fault-injection suite's summary: one table row per injected fault (issue 6).

Tests add rows to fault_analysis.TABLE as they measure; at the end of the run the table is
printed in the terminal summary and written to run_output/fault_table.md.
"""

from fault_analysis import TABLE
from fault_support import ROOT

OUTPUT = ROOT / 'run_output' / 'fault_table.md'


def pytest_terminal_summary(terminalreporter):
    """Print the fault table and write it to run_output/fault_table.md."""
    if not TABLE.rows:
        return
    text = TABLE.markdown()
    terminalreporter.section('fault injection summary')
    for line in text.splitlines():
        terminalreporter.write_line(line)
    OUTPUT.parent.mkdir(parents=True, exist_ok=True)
    OUTPUT.write_text('# Fault injection summary\n\n' + TABLE.NOTE + '\n\n' + text + '\n')
    terminalreporter.write_line(f'written to {OUTPUT}')
