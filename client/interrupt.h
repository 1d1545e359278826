// Ctrl-C for the commands that follow a run (watch, submit --wait, logs --follow): SIGINT and
// SIGTERM set a flag that the receive loops poll, so that they leave cleanly (restoring the
// terminal) instead of dying in the middle of a redraw.
#pragma once

namespace shearcell::client {

/// Installs the handler (without SA_RESTART, so that a blocking poll returns EINTR).
void install_interrupt_handler();
/// Whether SIGINT or SIGTERM arrived since install_interrupt_handler().
bool interrupted();

}  // namespace shearcell::client
