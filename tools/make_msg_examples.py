"""Regenerate the shipped example data in msg_examples/ (run from the repository root)."""

from bayes_cad_ros.problems.calibration import write_paper_contacts

if __name__ == "__main__":
    write_paper_contacts("msg_examples/paper_contacts.yaml")
    print("wrote msg_examples/paper_contacts.yaml")
