"""Contact files, YAML or MCAP, behind one reader (:func:`load_contacts`).

Apart from :mod:`bayes_cad_ros.api` so that ``bayes-cad check`` reads contacts without importing the
solver's entry points; the MCAP reader (and ``rosbags``) is imported only for an MCAP file.
"""

import os

from ..problems.contacts import Contact, ContactFileError, load_contacts_yaml
from ..safe_input import read_file


def load_contacts(path: str) -> list[Contact]:
    """Read contacts from a YAML list of contact messages or an MCAP bag (a file or a directory).

    Parameters
    ----------
    path : str
        An MCAP file (by its magic bytes or ``.mcap`` name), a directory of them, or YAML.

    Returns
    -------
    list of Contact
        In file order (a bag: the node's accepted contacts when it recorded them).

    Raises
    ------
    ContactFileError, BagError
        The file cannot be read or holds no contacts.
    """
    if os.path.isdir(path) or path.endswith(".mcap"):
        return _read_bag(path)
    head = read_file(path, 0, ContactFileError, head=8)      # a regular file: never blocks on a FIFO
    return _read_bag(path) if head.startswith(b"\x89MCAP") else load_contacts_yaml(path)


def _read_bag(path: str) -> list[Contact]:
    from .bag import read_contacts           # lazy: the MCAP reader and rosbags' type store cost ~50 ms to import
    return read_contacts(path)
