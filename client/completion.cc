#include "completion.h"

#include <CLI/CLI.hpp>
#include <set>
#include <stdexcept>

namespace shearcell::client {

namespace {

/// Every name of `app`'s options ("--out", "-q", ...), and those that take a value.
void option_names(const CLI::App& app, std::set<std::string>& names,
                  std::set<std::string>& with_value) {
  for (const CLI::Option* o : app.get_options()) {
    if (o->get_positional()) continue;
    for (const std::string& l : o->get_lnames()) {
      names.insert("--" + l);
      if (o->get_items_expected_max() > 0) with_value.insert("--" + l);
    }
    for (const std::string& s : o->get_snames()) {
      names.insert("-" + s);
      if (o->get_items_expected_max() > 0) with_value.insert("-" + s);
    }
  }
}

std::string join(const std::set<std::string>& words) {
  std::string out;
  for (const std::string& w : words) out += (out.empty() ? "" : " ") + w;
  return out;
}

}  // namespace

std::string completion_script(const CLI::App& app, const std::string& shell) {
  if (shell != "bash" && shell != "zsh")
    throw std::invalid_argument("completion: expected bash or zsh, got \"" + shell + "\"");
  std::set<std::string> top, top_values, subcommands;
  option_names(app, top, top_values);
  std::string cases;
  for (const CLI::App* sub : app.get_subcommands([](const CLI::App*) { return true; })) {
    std::set<std::string> names, with_value;
    option_names(*sub, names, with_value);
    names.insert(top.begin(), top.end());  // the connection options may follow the subcommand
    std::string pattern = sub->get_name();
    subcommands.insert(sub->get_name());
    for (const std::string& n : sub->get_aliases()) {
      subcommands.insert(n);
      pattern += "|" + n;
    }
    cases += "    " + pattern + ") words=\"" + join(names) + "\" ;;\n";
  }
  std::string script = shell == "zsh" ? "#compdef shearcell\nautoload -U +X bashcompinit && bashcompinit\n"
                                      : "";
  script +=
      "# " + shell + " completion for shearcell: eval \"$(shearcell completion " + shell +
      ")\"\n"
      "_shearcell() {\n"
      "  local cur=${COMP_WORDS[COMP_CWORD]} prev=${COMP_WORDS[COMP_CWORD-1]} sub= i words\n"
      "  for ((i = 1; i < COMP_CWORD; i++)); do\n"
      "    case ${COMP_WORDS[i]} in\n"
      "      " + [&] {
        std::string alts;
        for (const std::string& v : top_values) alts += (alts.empty() ? "" : "|") + v;
        return alts.empty() ? std::string("--never-a-value") : alts;
      }() + ") ((i++)) ;;\n"
      "      -*) ;;\n"
      "      *) sub=${COMP_WORDS[i]}; break ;;\n"
      "    esac\n"
      "  done\n"
      "  case $prev in\n"
      "    --output|-o) COMPREPLY=($(compgen -W \"table wide json\" -- \"$cur\")); return ;;\n"
      "    --color) COMPREPLY=($(compgen -W \"none velocity\" -- \"$cur\")); return ;;\n"
      "    --state) COMPREPLY=($(compgen -W \"pending running paused succeeded failed "
      "cancelled\" -- \"$cur\")); return ;;\n"
      "  esac\n"
      "  case $sub in\n"
      "    '') words=\"" + join(subcommands) + " " + join(top) + "\" ;;\n" + cases +
      "  esac\n"
      "  if [[ -z $sub || $cur == -* ]]; then\n"
      "    COMPREPLY=($(compgen -W \"$words\" -- \"$cur\"))\n"
      "  else\n"
      "    COMPREPLY=($(compgen -f -- \"$cur\"))\n"
      "  fi\n"
      "}\n"
      "complete -o default -F _shearcell shearcell\n";
  return script;
}

}  // namespace shearcell::client
