"""write_outputs: a stop signal as the outputs are renamed into place or cleaned up."""

import os
import signal

import pytest

from prr_dynamics_ros.tools.cli import Staged, write_outputs


def work_writing(target):
    def work(staged):
        staged.file(target).write_text('complete\n')
    return work


@pytest.mark.parametrize('sig, code, word', [(signal.SIGINT, 130, 'interrupted'),
                                             (signal.SIGTERM, 143, 'terminated')])
@pytest.mark.parametrize('moment', ['commit', 'discard'])
def test_a_stop_signal_after_the_outputs_are_in_place(tmp_path, monkeypatch, capsys, sig, code,
                                                      word, moment):
    # The signal lands at the end of the rename into place, or during the clean-up after it:
    # the output is complete, the temporary files (and the replaced old output) are gone, and
    # the tool says it was stopped with its outputs written (not "nothing written").
    target = tmp_path / 'result.txt'
    target.write_text('old\n')
    method = getattr(Staged, moment)

    def then_signal(self):
        result = method(self)
        if moment == 'commit' or not getattr(self, 'signalled', False):
            self.signalled = True
            os.kill(os.getpid(), sig)
        return result

    monkeypatch.setattr(Staged, moment, then_signal)
    try:
        result = write_outputs('tool', work_writing(target), (OSError,))
    except KeyboardInterrupt:
        pytest.fail('the stop signal escaped write_outputs')
    assert result == code
    assert capsys.readouterr().err == f'tool: {word}; the outputs were complete and are written\n'
    assert target.read_text() == 'complete\n'
    assert sorted(p.name for p in tmp_path.iterdir()) == ['result.txt']


def test_a_stop_signal_during_the_work_writes_nothing(tmp_path, capsys):
    target = tmp_path / 'result.txt'

    def work(staged):
        staged.file(target).write_text('half')
        os.kill(os.getpid(), signal.SIGINT)

    assert write_outputs('tool', work, (OSError,)) == 130
    assert capsys.readouterr().err == 'tool: interrupted; nothing written\n'
    assert list(tmp_path.iterdir()) == []
